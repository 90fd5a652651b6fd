//! Writing one episode: [`EpisodeWriter`].

use crate::view::{ViewChannel, raw_image};
use crate::{DatasetError, topics, wire_bytes};
use foxglove::Encode;
use glam::{DMat3, DQuat, DVec3};
use mcap::records::MessageHeader;
use shm_types::{
    ImageHeader, JointState, Message, OperatorCommand, PredicateState, WorldTruth, service,
};
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::PathBuf;

/// The pinhole camera of the scene.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Vertical field of view, rad.
    pub fov_y_rad: f64,
    /// Eye position, m, world frame.
    pub eye_m: [f64; 3],
    /// The point looked at, m, world frame.
    pub target_m: [f64; 3],
}

impl Camera {
    /// Focal length in pixels (square pixels; the vertical field of view sets it).
    pub fn focal_px(&self) -> f64 {
        self.height as f64 / 2.0 / (self.fov_y_rad / 2.0).tan()
    }

    /// The optical frame (x right, y down, z forward) in the world frame: position and
    /// rotation `[x, y, z, w]`.
    pub fn optical_pose(&self) -> ([f64; 3], [f64; 4]) {
        let eye = DVec3::from_array(self.eye_m);
        let forward = (DVec3::from_array(self.target_m) - eye).normalize();
        let right = forward.cross(DVec3::Z).normalize();
        let down = forward.cross(right);
        let q = DQuat::from_mat3(&DMat3::from_cols(right, down, forward));
        (self.eye_m, q.to_array())
    }
}

/// What an episode file says about its run, beside the messages.
#[derive(Debug, Clone)]
pub struct EpisodeInfo {
    /// Ground facts in wire order (`(obj-in-drawer sugar_box)`, ...).
    pub facts: Vec<String>,
    /// Ground operators in index order (`(grasp-obj sugar_box)`, ...).
    pub operators: Vec<String>,
    /// The planning domain's objects in index order (operator arguments).
    pub objects: Vec<String>,
    /// Joint names in wire order (7 arm joints, 2 fingers).
    pub joint_names: Vec<String>,
    /// Scene object names in `WorldTruth` slot order.
    pub scene_objects: Vec<String>,
    /// The camera.
    pub camera: Camera,
    /// Robot base pose in the world frame: position, rotation `[x, y, z, w]`.
    pub robot_base: ([f64; 3], [f64; 4]),
    /// Free-form facts of the run (task, seed, prefix, rate, ...).
    pub run: BTreeMap<String, String>,
    /// Files to attach: name, media type, content.
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

/// Which camera stream an image belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ImageKind {
    /// RGB8.
    Rgb,
    /// f32 depth, m.
    Depth,
    /// u8 segmentation ids.
    Seg,
}

impl ImageKind {
    /// All three, in publishing order.
    pub const ALL: [ImageKind; 3] = [ImageKind::Rgb, ImageKind::Depth, ImageKind::Seg];

    /// The wire service.
    pub fn service(self) -> &'static str {
        match self {
            ImageKind::Rgb => service::CAMERA_RGB,
            ImageKind::Depth => service::CAMERA_DEPTH,
            ImageKind::Seg => service::CAMERA_SEG,
        }
    }

    /// The viewer topic.
    pub fn topic(self) -> &'static str {
        match self {
            ImageKind::Rgb => topics::RGB,
            ImageKind::Depth => topics::DEPTH,
            ImageKind::Seg => topics::SEG,
        }
    }

    pub(crate) fn encoding(self) -> &'static str {
        match self {
            ImageKind::Rgb => "rgb8",
            ImageKind::Depth => "32FC1",
            ImageKind::Seg => "mono8",
        }
    }
}

/// The wire topic of a service.
pub(crate) fn wire_topic(service: &str) -> String {
    format!("{}{service}", topics::WIRE_PREFIX)
}

/// Channel ids of one file.
struct Channels {
    /// The viewer channels by topic ([`ViewChannel::all`]).
    view: BTreeMap<&'static str, u16>,
    /// The wire channels of the camera streams.
    wire_images: BTreeMap<ImageKind, u16>,
    wire_joint: u16,
    wire_truth: u16,
    wire_predicates: u16,
    wire_operator: u16,
}

/// Writes one episode. Every method takes the wire message as the pipeline published it;
/// nothing is written twice by the caller.
pub struct EpisodeWriter<W: Write + Seek> {
    path: PathBuf,
    mcap: mcap::Writer<W>,
    info: EpisodeInfo,
    ch: Channels,
    counts: BTreeMap<String, u64>,
    buf: Vec<u8>,
}

impl<W: Write + Seek> EpisodeWriter<W> {
    /// Starts an episode file on `w` (`path` is only for error messages): schemas,
    /// channels, the run's metadata and attachments, and the static frames at time 0.
    pub fn create(w: W, path: impl Into<PathBuf>, info: EpisodeInfo) -> Result<Self, DatasetError> {
        let path = path.into();
        let werr = |source| DatasetError::Write {
            path: path.clone(),
            source,
        };
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .library(concat!("dpdl-dataset ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(werr)?;
        let no_meta = BTreeMap::new();
        let mut view = BTreeMap::new();
        for c in ViewChannel::all() {
            let id = mcap
                .add_schema(&c.schema_name, &c.schema_encoding, &c.schema)
                .map_err(werr)?;
            let channel = mcap
                .add_channel(id, c.topic, c.message_encoding, &no_meta)
                .map_err(werr)?;
            view.insert(c.topic, channel);
        }
        let mut wire_images = BTreeMap::new();
        for kind in ImageKind::ALL {
            let wire =
                Self::wire_channel::<ImageHeader>(&mut mcap, kind.service()).map_err(werr)?;
            wire_images.insert(kind, wire);
        }
        let ch = Channels {
            view,
            wire_images,
            wire_joint: Self::wire_channel::<JointState>(&mut mcap, service::JOINT_STATE)
                .map_err(werr)?,
            wire_truth: Self::wire_channel::<WorldTruth>(&mut mcap, service::WORLD_TRUTH)
                .map_err(werr)?,
            wire_predicates: Self::wire_channel::<PredicateState>(&mut mcap, service::PREDICATES)
                .map_err(werr)?,
            wire_operator: Self::wire_channel::<OperatorCommand>(&mut mcap, service::OPERATOR)
                .map_err(werr)?,
        };

        let json_list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
        let mut meta: BTreeMap<String, String> = info.run.clone();
        meta.insert("format".into(), topics::FORMAT.into());
        meta.insert("facts".into(), json_list(&info.facts));
        meta.insert("operators".into(), json_list(&info.operators));
        meta.insert("objects".into(), json_list(&info.objects));
        meta.insert("joint_names".into(), json_list(&info.joint_names));
        meta.insert("scene_objects".into(), json_list(&info.scene_objects));
        meta.insert(
            "camera".into(),
            serde_json::to_string(&info.camera).expect("camera serializes"),
        );
        mcap.write_metadata(&mcap::records::Metadata {
            name: "dpdl.episode".into(),
            metadata: meta,
        })
        .map_err(werr)?;
        for (name, media_type, data) in &info.attachments {
            mcap.attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: name.clone(),
                media_type: media_type.clone(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(werr)?;
        }
        let mut writer = Self {
            path,
            mcap,
            info,
            ch,
            counts: BTreeMap::new(),
            buf: Vec::new(),
        };
        let statics = writer.info.static_transforms();
        writer.fox(topics::TF_STATIC, 0, 0, 0, &statics)?;
        Ok(writer)
    }

    fn wire_channel<T: Message>(
        mcap: &mut mcap::Writer<W>,
        service: &str,
    ) -> Result<u16, mcap::McapError> {
        // SAFETY: type_name() only returns the derive's constant string.
        let name = unsafe { <T as iceoryx2::prelude::ZeroCopySend>::type_name() };
        let layout = format!(
            "#[repr(C)] {name}, {} bytes, align {}: the layout is tabled in shm-types/README.md",
            size_of::<T>(),
            align_of::<T>()
        );
        let id = mcap.add_schema(name, topics::WIRE_ENCODING, layout.as_bytes())?;
        mcap.add_channel(
            id,
            &wire_topic(service),
            topics::WIRE_ENCODING,
            &BTreeMap::new(),
        )
    }

    fn put(
        &mut self,
        channel: u16,
        topic: &str,
        seq: u64,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        self.mcap
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: channel,
                    sequence: seq as u32,
                    log_time: log_ns,
                    publish_time: publish_ns,
                },
                data,
            )
            .map_err(|source| DatasetError::Write {
                path: self.path.clone(),
                source,
            })?;
        *self.counts.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    /// A viewer message on its topic's channel.
    fn fox<M: Encode>(
        &mut self,
        topic: &'static str,
        seq: u64,
        log_ns: u64,
        publish_ns: u64,
        msg: &M,
    ) -> Result<(), DatasetError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        if let Some(n) = msg.encoded_len() {
            buf.reserve(n);
        }
        msg.encode(&mut buf).map_err(|e| DatasetError::Corrupt {
            path: self.path.clone(),
            what: format!("{topic}: encoding failed: {e}"),
        })?;
        let r = self.view(topic, seq, log_ns, publish_ns, &buf);
        self.buf = buf;
        r
    }

    /// Encoded bytes on a viewer topic's channel.
    fn view(
        &mut self,
        topic: &'static str,
        seq: u64,
        log_ns: u64,
        publish_ns: u64,
        data: &[u8],
    ) -> Result<(), DatasetError> {
        let channel = self.ch.view[topic];
        self.put(channel, topic, seq, log_ns, publish_ns, data)
    }

    fn wire<T: Message>(
        &mut self,
        channel: u16,
        service: &str,
        msg: &T,
    ) -> Result<(), DatasetError> {
        let h = *msg.header();
        self.put(
            channel,
            &wire_topic(service),
            h.seq,
            h.sim_time_ns,
            h.publish_ns,
            wire_bytes(msg),
        )
    }

    /// A joint state: `/joint_states` and its wire channel.
    pub fn joint_state(&mut self, js: &JointState) -> Result<(), DatasetError> {
        let h = js.header;
        let msg = self.info.joint_states(js);
        self.fox(
            topics::JOINT_STATES,
            h.seq,
            h.sim_time_ns,
            h.publish_ns,
            &msg,
        )?;
        self.wire(self.ch.wire_joint, service::JOINT_STATE, js)
    }

    /// A world truth: the objects', handle's and hand's frames on `/tf`, and its wire channel.
    pub fn world_truth(&mut self, wt: &WorldTruth) -> Result<(), DatasetError> {
        let h = wt.header;
        let msg = self.info.transforms(wt);
        self.fox(topics::TF, h.seq, h.sim_time_ns, h.publish_ns, &msg)?;
        self.wire(self.ch.wire_truth, service::WORLD_TRUTH, wt)
    }

    /// A predicate state: `/dpdl/predicates` with the fact names, and its wire channel.
    pub fn predicates(&mut self, p: &PredicateState) -> Result<(), DatasetError> {
        let h = p.header;
        let bytes = self.info.predicates_json(p);
        self.view(
            topics::PREDICATES,
            h.seq,
            h.sim_time_ns,
            h.publish_ns,
            &bytes,
        )?;
        self.wire(self.ch.wire_predicates, service::PREDICATES, p)
    }

    /// An operator decision: `/dpdl/operator` with names, and its wire channel.
    pub fn operator(&mut self, o: &OperatorCommand) -> Result<(), DatasetError> {
        let h = o.header;
        let bytes = self.info.operator_json(o);
        self.view(topics::OPERATOR, h.seq, h.sim_time_ns, h.publish_ns, &bytes)?;
        self.wire(self.ch.wire_operator, service::OPERATOR, o)
    }

    /// A camera image: its viewer topic (with the calibration, for RGB) and the wire
    /// channel of its header. `pixels` is `header.payload_len()` bytes.
    pub fn image(
        &mut self,
        kind: ImageKind,
        header: &ImageHeader,
        pixels: &[u8],
    ) -> Result<(), DatasetError> {
        let h = header.header;
        let t = h.sim_time_ns;
        self.fox(
            kind.topic(),
            h.seq,
            t,
            h.publish_ns,
            &raw_image(
                kind,
                header,
                foxglove::bytes::Bytes::copy_from_slice(pixels),
            ),
        )?;
        if kind == ImageKind::Rgb {
            let cal = self.info.calibration(header);
            self.fox(topics::CALIBRATION, h.seq, t, h.publish_ns, &cal)?;
        }
        self.wire(self.ch.wire_images[&kind], kind.service(), header)
    }

    /// Messages written so far, per topic.
    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Closes the file: `dpdl.counts` and `dpdl.drops` (what the caller dropped, per
    /// topic), then the MCAP summary. Returns the counts.
    pub fn finish(
        mut self,
        drops: &BTreeMap<String, u64>,
    ) -> Result<BTreeMap<String, u64>, DatasetError> {
        let werr = |source| DatasetError::Write {
            path: self.path.clone(),
            source,
        };
        let as_text = |m: &BTreeMap<String, u64>| -> BTreeMap<String, String> {
            m.iter().map(|(k, v)| (k.clone(), v.to_string())).collect()
        };
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: "dpdl.counts".into(),
                metadata: as_text(&self.counts),
            })
            .map_err(werr)?;
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: "dpdl.drops".into(),
                metadata: as_text(drops),
            })
            .map_err(werr)?;
        self.mcap.finish().map_err(werr)?;
        Ok(self.counts)
    }
}
