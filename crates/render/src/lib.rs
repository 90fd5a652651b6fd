//! The kitchen camera: headless, offscreen wgpu rendering of RGB, metric depth and
//! per-object segmentation.
//!
//! It takes a hardware GPU when there is one, else Vulkan lavapipe, else GL on llvmpipe
//! (no extra package), and says which adapter it got. On the GL backend a depth texture
//! cannot be copied to a buffer and `R32Float` is not a colour target (docs/dependencies.md), so depth
//! is written as `bitcast<u32>(metres)` into an `R32Uint` target, and segmentation ids into
//! another `R32Uint` target; the hardware depth buffer only does the z-test.

use dpdl_kitchen::{KitchenConfig, LinkShape, ObjectShape};
use glam::{DAffine3, DVec3, Mat4, Vec3};
use std::path::Path;
use wgpu::util::DeviceExt;

/// Segmentation id of the robot's links.
pub const SEG_ROBOT: u8 = 100;
/// Segmentation id of the drawer (its box).
pub const SEG_DRAWER: u8 = 101;
/// Segmentation id of the drawer handle.
pub const SEG_HANDLE: u8 = 102;
/// Segmentation id of the counter.
pub const SEG_COUNTER: u8 = 103;
/// Segmentation id of the robot's pedestal.
pub const SEG_PEDESTAL: u8 = 104;

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No adapter or device.
    #[error("no usable GPU adapter: {0}")]
    NoAdapter(String),
    /// A robot mesh file.
    #[error("{file}: {message}")]
    Mesh {
        /// The file.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// Reading a frame back failed.
    #[error("reading the frame back failed: {0}")]
    Readback(String),
}

/// One rendered frame, tightly packed, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// RGB8, 3 bytes a pixel.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis, m (0 = nothing hit).
    pub depth_m: Vec<f32>,
    /// Segmentation id a pixel (0 = background).
    pub seg: Vec<u8>,
}

impl Frame {
    /// The depth image as the wire carries it (`DepthF32M`: little-endian f32 a pixel),
    /// without a copy.
    pub fn depth_bytes(&self) -> &[u8] {
        // The targets this crate supports are little-endian, so the bytes are the wire's.
        bytemuck::cast_slice(&self.depth_m)
    }
}

/// Where the things of the scene are in one frame.
#[derive(Debug, Clone)]
pub struct SceneView<'a> {
    /// World poses of the robot's links (`Panda::links` order).
    pub links: &'a [DAffine3],
    /// World poses of the objects (scene order).
    pub objects: &'a [DAffine3],
    /// Drawer opening, m.
    pub drawer_opening_m: f64,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Instance {
    model: [[f32; 4]; 4],
    color: [f32; 4],
    seg: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Camera {
    view_proj: [[f32; 4]; 4],
    view: [[f32; 4]; 4],
}

struct Mesh {
    buffer: wgpu::Buffer,
    count: u32,
}

/// What a draw uses: a mesh and where it goes.
enum Part {
    Link {
        link: usize,
        mesh: usize,
        local: DAffine3,
    },
    Fixed {
        mesh: usize,
        model: DAffine3,
        color: [f32; 3],
        seg: u8,
    },
    Drawer {
        mesh: usize,
        local: DAffine3,
        color: [f32; 3],
        seg: u8,
    },
    Object {
        index: usize,
        mesh: usize,
        scale: DVec3,
        color: [f32; 3],
        seg: u8,
    },
}

const ALIGN: u64 = 256;

/// The camera of the kitchen.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    camera_buf: wgpu::Buffer,
    instance_buf: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    meshes: Vec<Mesh>,
    parts: Vec<Part>,
    targets: [wgpu::Texture; 3],
    /// Views of `targets` and of the z-test buffer, made once.
    target_views: [wgpu::TextureView; 3],
    depth_view: wgpu::TextureView,
    readback: [wgpu::Buffer; 3],
    width: u32,
    height: u32,
    padded_row: [u32; 3],
    adapter: String,
    scene: KitchenConfig,
}

fn unit_box() -> Vec<Vertex> {
    let mut v = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let n = Vec3::AXES[axis] * sign;
            let (u, w) = (Vec3::AXES[(axis + 1) % 3], Vec3::AXES[(axis + 2) % 3]);
            let c = n * 0.5;
            let corners = [
                c - u * 0.5 - w * 0.5,
                c + u * 0.5 - w * 0.5,
                c + u * 0.5 + w * 0.5,
                c - u * 0.5 + w * 0.5,
            ];
            let order: [usize; 6] = if sign > 0.0 {
                [0, 1, 2, 0, 2, 3]
            } else {
                [0, 2, 1, 0, 3, 2]
            };
            for i in order {
                v.push(Vertex {
                    position: corners[i].to_array(),
                    normal: n.to_array(),
                });
            }
        }
    }
    v
}

/// A cylinder of diameter 1 and height 1 along z, 24 sides.
fn unit_cylinder() -> Vec<Vertex> {
    let n = 24;
    let mut v = Vec::new();
    for k in 0..n {
        let a0 = k as f32 / n as f32 * std::f32::consts::TAU;
        let a1 = (k + 1) as f32 / n as f32 * std::f32::consts::TAU;
        let p = |a: f32, z: f32| Vec3::new(0.5 * a.cos(), 0.5 * a.sin(), z);
        let r = |a: f32| Vec3::new(a.cos(), a.sin(), 0.0);
        for (pos, nor) in [
            (p(a0, -0.5), r(a0)),
            (p(a1, -0.5), r(a1)),
            (p(a1, 0.5), r(a1)),
            (p(a0, -0.5), r(a0)),
            (p(a1, 0.5), r(a1)),
            (p(a0, 0.5), r(a0)),
            (Vec3::new(0.0, 0.0, 0.5), Vec3::Z),
            (p(a0, 0.5), Vec3::Z),
            (p(a1, 0.5), Vec3::Z),
            (Vec3::new(0.0, 0.0, -0.5), Vec3::NEG_Z),
            (p(a1, -0.5), Vec3::NEG_Z),
            (p(a0, -0.5), Vec3::NEG_Z),
        ] {
            v.push(Vertex {
                position: pos.to_array(),
                normal: nor.to_array(),
            });
        }
    }
    v
}

fn stl_mesh(path: &Path, scale: Vec3) -> Result<Vec<Vertex>, RenderError> {
    let file = path.display().to_string();
    let mut f = std::fs::File::open(path).map_err(|e| RenderError::Mesh {
        file: file.clone(),
        message: e.to_string(),
    })?;
    let mesh = stl_io::read_stl(&mut f).map_err(|e| RenderError::Mesh {
        file,
        message: e.to_string(),
    })?;
    let mut v = Vec::with_capacity(mesh.faces.len() * 3);
    for t in &mesh.faces {
        let p: Vec<Vec3> = t
            .vertices
            .iter()
            .map(|&i| {
                let q = mesh.vertices[i];
                Vec3::new(q[0], q[1], q[2]) * scale
            })
            .collect();
        let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
        for q in p {
            v.push(Vertex {
                position: q.to_array(),
                normal: n.to_array(),
            });
        }
    }
    Ok(v)
}

fn scaled(center: DVec3, size: DVec3) -> DAffine3 {
    DAffine3::from_scale_rotation_translation(size, glam::DQuat::IDENTITY, center)
}

const SHADER: &str = r#"
struct Camera { view_proj: mat4x4<f32>, view: mat4x4<f32> };
struct Instance { model: mat4x4<f32>, color: vec4<f32>, seg: vec4<u32> };
@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var<uniform> inst: Instance;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) normal: vec3<f32>,
    @location(1) view_depth: f32,
};

@vertex
fn vs(@location(0) position: vec3<f32>, @location(1) normal: vec3<f32>) -> VsOut {
    let world = inst.model * vec4<f32>(position, 1.0);
    var out: VsOut;
    out.clip = camera.view_proj * world;
    // Normals under a non-uniform scale: good enough for boxes and cylinders, which are
    // only ever scaled along their own axes.
    out.normal = normalize((inst.model * vec4<f32>(normal, 0.0)).xyz);
    out.view_depth = -(camera.view * world).z;
    return out;
}

struct FsOut {
    @location(0) color: vec4<f32>,
    @location(1) seg: u32,
    @location(2) depth: u32,
};

@fragment
fn fs(in: VsOut, @builtin(front_facing) front: bool) -> FsOut {
    var n = normalize(in.normal);
    if (!front) { n = -n; }
    let light = normalize(vec3<f32>(0.4, 0.3, 1.0));
    let shade = 0.35 + 0.65 * max(dot(n, light), 0.0);
    var out: FsOut;
    out.color = vec4<f32>(inst.color.rgb * shade, 1.0);
    out.seg = inst.seg.x;
    out.depth = bitcast<u32>(in.view_depth);
    return out;
}
"#;

const FORMATS: [wgpu::TextureFormat; 3] = [
    wgpu::TextureFormat::Rgba8Unorm,
    wgpu::TextureFormat::R32Uint,
    wgpu::TextureFormat::R32Uint,
];

impl Renderer {
    /// A renderer of `scene` at `width` x `height`.
    pub fn new(scene: &KitchenConfig, width: u32, height: u32) -> Result<Self, RenderError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::all(),
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("dpdl-render"),
            required_limits: wgpu::Limits::downlevel_defaults(),
            ..Default::default()
        }))
        .map_err(|e| RenderError::NoAdapter(e.to_string()))?;

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("kitchen"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let uniform = |binding: u32, dynamic: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: dynamic,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: None,
            entries: &[uniform(0, false), uniform(1, true)],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: None,
            bind_group_layouts: &[Some(&layout)],
            ..Default::default()
        });
        let color_targets: Vec<Option<wgpu::ColorTargetState>> = FORMATS
            .iter()
            .map(|&format| {
                Some(wgpu::ColorTargetState {
                    format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })
            })
            .collect();
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("kitchen"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
                })],
            },
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &color_targets,
            }),
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            multiview_mask: None,
            cache: None,
        });

        // Meshes: 0 = unit box, 1 = unit cylinder, then one per robot mesh.
        let mut vertex_lists = vec![unit_box(), unit_cylinder()];
        let mut parts = Vec::new();
        let panda =
            dpdl_kitchen::Panda::load(scene.urdf_path()).map_err(|e| RenderError::Mesh {
                file: scene.urdf_path().display().to_string(),
                message: e.to_string(),
            })?;
        for (li, l) in panda.links.iter().enumerate() {
            for (local, shape) in &l.shapes {
                let (mesh, local) = match shape {
                    LinkShape::Mesh { path, scale } => {
                        vertex_lists.push(stl_mesh(path, scale.as_vec3())?);
                        (vertex_lists.len() - 1, *local)
                    }
                    LinkShape::Box(s) => (0, *local * DAffine3::from_scale(*s)),
                    LinkShape::Cylinder(r, len) => (
                        1,
                        *local * DAffine3::from_scale(DVec3::new(2.0 * r, 2.0 * r, *len)),
                    ),
                    LinkShape::Sphere(r) | LinkShape::Capsule(r, _) => {
                        (1, *local * DAffine3::from_scale(DVec3::splat(2.0 * r)))
                    }
                };
                parts.push(Part::Link {
                    link: li,
                    mesh,
                    local,
                });
            }
        }
        let p = &scene.pedestal;
        parts.push(Part::Fixed {
            mesh: 0,
            model: scaled(DVec3::from_array(p.center_m), DVec3::from_array(p.size_m)),
            color: p.color,
            seg: SEG_PEDESTAL,
        });
        for (c, s) in scene.counter_boxes(0.004) {
            parts.push(Part::Fixed {
                mesh: 0,
                model: scaled(c, s),
                color: scene.counter.color,
                seg: SEG_COUNTER,
            });
        }
        let d = &scene.drawer;
        let (sx, sy, sz, w) = (d.size_m[0], d.size_m[1], d.size_m[2], d.wall_m);
        for (c, s) in [
            (
                DVec3::new(0.0, 0.0, -sz / 2.0 + w / 2.0),
                DVec3::new(sx, sy, w),
            ),
            (
                DVec3::new(-sx / 2.0 + w / 2.0, 0.0, 0.0),
                DVec3::new(w, sy, sz),
            ),
            (
                DVec3::new(sx / 2.0 - w / 2.0, 0.0, 0.0),
                DVec3::new(w, sy, sz),
            ),
            (
                DVec3::new(0.0, -sy / 2.0 + w / 2.0, 0.0),
                DVec3::new(sx, w, sz),
            ),
            (
                DVec3::new(0.0, sy / 2.0 - w / 2.0, 0.0),
                DVec3::new(sx, w, sz),
            ),
        ] {
            parts.push(Part::Drawer {
                mesh: 0,
                local: scaled(c, s),
                color: d.color,
                seg: SEG_DRAWER,
            });
        }
        let handle =
            DAffine3::from_translation(DVec3::new(-(sx / 2.0 + d.handle_standoff_m), 0.0, 0.0))
                * DAffine3::from_rotation_x(std::f64::consts::FRAC_PI_2)
                * DAffine3::from_scale(DVec3::new(
                    d.handle_diameter_m,
                    d.handle_diameter_m,
                    d.handle_length_m,
                ));
        parts.push(Part::Drawer {
            mesh: 1,
            local: handle,
            color: [0.75, 0.75, 0.78],
            seg: SEG_HANDLE,
        });
        for (i, o) in scene.objects.iter().enumerate() {
            let (mesh, scale) = match o.shape {
                ObjectShape::Box => (0, DVec3::from_array(o.size_m)),
                ObjectShape::Cylinder => (1, DVec3::new(o.size_m[0], o.size_m[0], o.size_m[2])),
            };
            parts.push(Part::Object {
                index: i,
                mesh,
                scale,
                color: o.color,
                seg: o.seg_id,
            });
        }
        let meshes = vertex_lists
            .iter()
            .map(|v| Mesh {
                buffer: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: None,
                    contents: bytemuck::cast_slice(v),
                    usage: wgpu::BufferUsages::VERTEX,
                }),
                count: v.len() as u32,
            })
            .collect();

        let camera_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera"),
            size: std::mem::size_of::<Camera>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let instance_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("instances"),
            size: ALIGN * parts.len() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: camera_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: &instance_buf,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<Instance>() as u64),
                    }),
                },
            ],
        });
        let extent = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let texture = |format: wgpu::TextureFormat, usage: wgpu::TextureUsages| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: None,
                size: extent,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let targets = FORMATS.map(|f| {
            texture(
                f,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            )
        });
        let depth_test = texture(
            wgpu::TextureFormat::Depth32Float,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let padded_row = [4u32, 4, 4].map(|bpp| (width * bpp).div_ceil(256) * 256);
        let readback = padded_row.map(|row| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("readback"),
                size: row as u64 * height as u64,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            })
        });
        Ok(Self {
            device,
            queue,
            pipeline,
            camera_buf,
            instance_buf,
            bind_group,
            meshes,
            parts,
            target_views: targets
                .each_ref()
                .map(|t| t.create_view(&Default::default())),
            depth_view: depth_test.create_view(&Default::default()),
            targets,
            readback,
            width,
            height,
            padded_row,
            adapter: adapter_name,
            scene: scene.clone(),
        })
    }

    /// The adapter in use, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Gl, Cpu)`.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// The camera's view and projection matrices (right-handed, depth 0..1).
    pub fn camera_matrices(&self) -> (Mat4, Mat4) {
        let c = &self.scene.camera;
        let view = glam::camera::rh::view::look_at_mat4(
            DVec3::from_array(c.eye_m).as_vec3(),
            DVec3::from_array(c.target_m).as_vec3(),
            Vec3::Z,
        );
        let proj = glam::camera::rh::proj::directx::perspective(
            c.fov_y_rad as f32,
            self.width as f32 / self.height as f32,
            c.near_m as f32,
            c.far_m as f32,
        );
        (view, proj)
    }

    /// Pixel (column, row) where the world point `p` projects, if it is in view.
    pub fn project(&self, p: DVec3) -> Option<(u32, u32)> {
        let (view, proj) = self.camera_matrices();
        let clip = proj * view * p.as_vec3().extend(1.0);
        if clip.w <= 0.0 {
            return None;
        }
        let ndc = clip.truncate() / clip.w;
        let x = (ndc.x + 1.0) / 2.0 * self.width as f32;
        let y = (1.0 - ndc.y) / 2.0 * self.height as f32;
        (x >= 0.0 && y >= 0.0 && x < self.width as f32 && y < self.height as f32)
            .then_some((x as u32, y as u32))
    }

    /// Depth along the optical axis of the world point `p`, m.
    pub fn view_depth(&self, p: DVec3) -> f64 {
        let (view, _) = self.camera_matrices();
        -(view * p.as_vec3().extend(1.0)).z as f64
    }

    /// Renders one frame and reads it back.
    pub fn render(&mut self, view: &SceneView) -> Result<Frame, RenderError> {
        let (v, p) = self.camera_matrices();
        let cam = Camera {
            view_proj: (p * v).to_cols_array_2d(),
            view: v.to_cols_array_2d(),
        };
        self.queue
            .write_buffer(&self.camera_buf, 0, bytemuck::bytes_of(&cam));
        let drawer = DAffine3::from_translation(self.scene.drawer_center(view.drawer_opening_m));
        let mut staging = vec![0u8; ALIGN as usize * self.parts.len()];
        for (k, part) in self.parts.iter().enumerate() {
            let (model, color, seg) = match part {
                Part::Link { link, local, .. } => (
                    view.links.get(*link).copied().unwrap_or(DAffine3::IDENTITY) * *local,
                    [0.92, 0.92, 0.94],
                    SEG_ROBOT,
                ),
                Part::Fixed {
                    model, color, seg, ..
                } => (*model, *color, *seg),
                Part::Drawer {
                    local, color, seg, ..
                } => (drawer * *local, *color, *seg),
                Part::Object {
                    index,
                    scale,
                    color,
                    seg,
                    ..
                } => (
                    view.objects
                        .get(*index)
                        .copied()
                        .unwrap_or(DAffine3::IDENTITY)
                        * DAffine3::from_scale(*scale),
                    *color,
                    *seg,
                ),
            };
            let m = Mat4::from(glam::Affine3A::from_mat3_translation(
                model.matrix3.as_mat3(),
                model.translation.as_vec3(),
            ));
            let inst = Instance {
                model: m.to_cols_array_2d(),
                color: [color[0], color[1], color[2], 1.0],
                seg: [seg as u32, 0, 0, 0],
            };
            let off = k * ALIGN as usize;
            staging[off..off + std::mem::size_of::<Instance>()]
                .copy_from_slice(bytemuck::bytes_of(&inst));
        }
        self.queue.write_buffer(&self.instance_buf, 0, &staging);

        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let clears = [
                wgpu::Color {
                    r: 0.62,
                    g: 0.66,
                    b: 0.72,
                    a: 1.0,
                },
                wgpu::Color::TRANSPARENT,
                wgpu::Color::TRANSPARENT,
            ];
            let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = self
                .target_views
                .iter()
                .zip(clears)
                .map(|(view, clear)| {
                    Some(wgpu::RenderPassColorAttachment {
                        view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(clear),
                            store: wgpu::StoreOp::Store,
                        },
                    })
                })
                .collect();
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("kitchen"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &self.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            pass.set_pipeline(&self.pipeline);
            for (k, part) in self.parts.iter().enumerate() {
                let mesh = match part {
                    Part::Link { mesh, .. }
                    | Part::Fixed { mesh, .. }
                    | Part::Drawer { mesh, .. }
                    | Part::Object { mesh, .. } => *mesh,
                };
                pass.set_bind_group(0, &self.bind_group, &[(k as u64 * ALIGN) as u32]);
                pass.set_vertex_buffer(0, self.meshes[mesh].buffer.slice(..));
                pass.draw(0..self.meshes[mesh].count, 0..1);
            }
        }
        for (i, t) in self.targets.iter().enumerate() {
            enc.copy_texture_to_buffer(
                t.as_image_copy(),
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback[i],
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(self.padded_row[i]),
                        rows_per_image: Some(self.height),
                    },
                },
                wgpu::Extent3d {
                    width: self.width,
                    height: self.height,
                    depth_or_array_layers: 1,
                },
            );
        }
        self.queue.submit([enc.finish()]);
        for b in &self.readback {
            b.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let (w, h) = (self.width as usize, self.height as usize);
        let mut frame = Frame {
            width: self.width,
            height: self.height,
            rgb: Vec::with_capacity(w * h * 3),
            depth_m: Vec::with_capacity(w * h),
            seg: Vec::with_capacity(w * h),
        };
        for (i, b) in self.readback.iter().enumerate() {
            {
                let data = b
                    .slice(..)
                    .get_mapped_range()
                    .map_err(|e| RenderError::Readback(format!("{e:?}")))?;
                let row = self.padded_row[i] as usize;
                for y in 0..h {
                    let r = &data[y * row..y * row + w * 4];
                    match i {
                        0 => r
                            .chunks_exact(4)
                            .for_each(|p| frame.rgb.extend_from_slice(&p[..3])),
                        1 => r.chunks_exact(4).for_each(|p| frame.seg.push(p[0])),
                        _ => r.chunks_exact(4).for_each(|p| {
                            frame
                                .depth_m
                                .push(f32::from_le_bytes([p[0], p[1], p[2], p[3]]))
                        }),
                    }
                }
            }
            b.unmap();
        }
        Ok(frame)
    }
}
