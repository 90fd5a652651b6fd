//! The viewer channels: wire messages made into what Foxglove shows (its protobuf schemas,
//! and JSON with names for the predicates and the operator). The recorder writes these
//! into MCAP and the live view (`dpdl-view`) serves them on a WebSocket, from this one
//! place, so that a Foxglove layout made for a recording works live.

use crate::topics;
use crate::writer::{EpisodeInfo, ImageKind};
use foxglove::Encode;
use foxglove::messages::{
    CameraCalibration, FrameTransform, FrameTransforms, JointState as FoxJoint, JointStates,
    Quaternion, RawImage, Timestamp, Vector3,
};
use shm_types::{
    ImageHeader, JointState, NO_OPERATOR, OperatorCommand, OperatorStatus, PredicateState,
    WorldTruth,
};

/// How a viewer channel is described: topic, schema and message encoding.
#[derive(Debug, Clone)]
pub struct ViewChannel {
    /// The topic (`/camera/rgb`, ...).
    pub topic: &'static str,
    /// Schema name (`foxglove.RawImage`, `dpdl.Predicates`).
    pub schema_name: String,
    /// Schema encoding (`protobuf`, `jsonschema`).
    pub schema_encoding: String,
    /// The schema itself (a protobuf file descriptor set, or a JSON schema).
    pub schema: Vec<u8>,
    /// Message encoding (`protobuf`, `json`).
    pub message_encoding: &'static str,
}

impl ViewChannel {
    fn protobuf<M: Encode>(topic: &'static str) -> Self {
        let s = M::get_schema().expect("foxglove's well-known types have schemas");
        Self {
            topic,
            schema_name: s.name,
            schema_encoding: s.encoding,
            schema: s.data.into_owned(),
            message_encoding: "protobuf",
        }
    }

    fn json(topic: &'static str, name: &str, schema: &str) -> Self {
        Self {
            topic,
            schema_name: name.into(),
            schema_encoding: "jsonschema".into(),
            schema: schema.as_bytes().to_vec(),
            message_encoding: "json",
        }
    }

    /// Every viewer channel: the three camera streams, the calibration, joint states,
    /// `/tf`, `/tf_static`, the predicates and the operator.
    pub fn all() -> Vec<ViewChannel> {
        let mut all: Vec<ViewChannel> = ImageKind::ALL
            .iter()
            .map(|k| Self::protobuf::<RawImage>(k.topic()))
            .collect();
        all.extend([
            Self::protobuf::<CameraCalibration>(topics::CALIBRATION),
            Self::protobuf::<JointStates>(topics::JOINT_STATES),
            Self::protobuf::<FrameTransforms>(topics::TF),
            Self::protobuf::<FrameTransforms>(topics::TF_STATIC),
            Self::json(topics::PREDICATES, "dpdl.Predicates", PREDICATES_SCHEMA),
            Self::json(topics::OPERATOR, "dpdl.Operator", OPERATOR_SCHEMA),
        ]);
        all
    }
}

/// JSON schema of the predicates channel.
const PREDICATES_SCHEMA: &str = r#"{"title":"dpdl.Predicates","type":"object","properties":{
"sim_time_s":{"type":"number"},"frame_seq":{"type":"integer"},"compute_us":{"type":"integer"},
"true":{"type":"array","items":{"type":"string"},"description":"the facts that hold"},
"facts":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},
"p":{"type":"number"},"holds":{"type":"boolean"}}}}}}"#;

/// JSON schema of the operator channel.
const OPERATOR_SCHEMA: &str = r#"{"title":"dpdl.Operator","type":"object","properties":{
"sim_time_s":{"type":"number"},"frame_seq":{"type":"integer"},"status":{"type":"string"},
"operator":{"type":"string"},"index":{"type":"integer"},"args":{"type":"array",
"items":{"type":"string"}},"plan_epoch":{"type":"integer"}}}"#;

/// A protobuf timestamp of sim time.
pub(crate) fn ts(ns: u64) -> Option<Timestamp> {
    Some(Timestamp::new(
        (ns / 1_000_000_000) as u32,
        (ns % 1_000_000_000) as u32,
    ))
}

fn transform(t: u64, child: &str, position: [f64; 3], q: [f64; 4]) -> FrameTransform {
    FrameTransform {
        timestamp: ts(t),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: position[0],
            y: position[1],
            z: position[2],
        }),
        rotation: Some(Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    }
}

/// A camera image as `foxglove.RawImage` (`pixels` is `header.payload_len()` bytes;
/// taken, not copied).
pub fn raw_image(
    kind: ImageKind,
    header: &ImageHeader,
    pixels: foxglove::bytes::Bytes,
) -> RawImage {
    RawImage {
        timestamp: ts(header.header.sim_time_ns),
        frame_id: "camera".into(),
        width: header.width,
        height: header.height,
        encoding: kind.encoding().into(),
        step: header.row_stride_bytes,
        data: pixels,
    }
}

/// The viewer messages of one run, made from its wire messages with the names of its
/// [`EpisodeInfo`].
impl EpisodeInfo {
    /// The robot base and the camera in the world frame (`/tf_static`).
    pub fn static_transforms(&self) -> FrameTransforms {
        let (eye, q) = self.camera.optical_pose();
        let (base_p, base_q) = self.robot_base;
        FrameTransforms {
            transforms: vec![
                transform(0, "panda_link0", base_p, base_q),
                transform(0, "camera", eye, q),
            ],
        }
    }

    /// `/joint_states`, joints by name.
    pub fn joint_states(&self, js: &JointState) -> JointStates {
        let joints = (self.joint_names.iter().enumerate())
            .map(|(i, name)| FoxJoint {
                name: name.clone(),
                position: Some(js.position[i]),
                velocity: Some(js.velocity[i]),
                acceleration: None,
                effort: Some(js.effort[i]),
            })
            .collect();
        JointStates {
            timestamp: ts(js.header.sim_time_ns),
            joints,
        }
    }

    /// `/tf`: the objects', the drawer handle's and the hand's frames.
    pub fn transforms(&self, wt: &WorldTruth) -> FrameTransforms {
        let t = wt.header.sim_time_ns;
        let n = (wt.object_count as usize).min(wt.object_pose.len());
        let mut transforms: Vec<FrameTransform> = (self.scene_objects.iter())
            .zip(&wt.object_pose[..n])
            .map(|(name, p)| transform(t, name, p.position_m, p.orientation_xyzw))
            .collect();
        for (frame, p) in [
            ("drawer_handle", wt.handle_pose),
            ("panda_hand_tcp", wt.tcp_pose),
        ] {
            transforms.push(transform(t, frame, p.position_m, p.orientation_xyzw));
        }
        FrameTransforms { transforms }
    }

    /// `/camera/calibration` for an image of this size: the scene's pinhole camera.
    pub fn calibration(&self, header: &ImageHeader) -> CameraCalibration {
        let f = self.camera.focal_px();
        let (cx, cy) = (header.width as f64 / 2.0, header.height as f64 / 2.0);
        CameraCalibration {
            timestamp: ts(header.header.sim_time_ns),
            frame_id: "camera".into(),
            width: header.width,
            height: header.height,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: vec![f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
            r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: vec![f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        }
    }

    /// `/dpdl/predicates`: each fact by name with its probability, and those that hold.
    pub fn predicates_json(&self, p: &PredicateState) -> Vec<u8> {
        let h = p.header;
        let n = (p.count as usize).min(self.facts.len());
        let facts: Vec<serde_json::Value> = (0..n)
            .map(|i| {
                serde_json::json!({"name": self.facts[i], "p": p.probability[i], "holds": p.get(i)})
            })
            .collect();
        let holding: Vec<&String> = (0..n)
            .filter(|&i| p.get(i))
            .map(|i| &self.facts[i])
            .collect();
        let json = serde_json::json!({
            "sim_time_s": h.sim_time_ns as f64 * 1e-9,
            "frame_seq": h.trace.frame_seq,
            "compute_us": p.compute_us,
            "true": holding,
            "facts": facts,
        });
        serde_json::to_vec(&json).expect("JSON values serialize")
    }

    /// The operator's name as the arbiter's ground operator table spells it.
    pub fn operator_name(&self, o: &OperatorCommand) -> String {
        match o.status() {
            Some(OperatorStatus::Running) if o.operator_index != NO_OPERATOR => self
                .operators
                .get(o.operator_index as usize)
                .cloned()
                .unwrap_or_else(|| format!("operator #{}", o.operator_index)),
            Some(s) => format!("{s:?}"),
            None => format!("status {}", o.status),
        }
    }

    /// `/dpdl/operator`: the decision with the operator's and its arguments' names.
    pub fn operator_json(&self, o: &OperatorCommand) -> Vec<u8> {
        let h = o.header;
        let args: Vec<String> = o.args[..(o.arg_count as usize).min(o.args.len())]
            .iter()
            .map(|&a| {
                (self.objects.get(a as usize))
                    .cloned()
                    .unwrap_or_else(|| format!("object #{a}"))
            })
            .collect();
        let json = serde_json::json!({
            "sim_time_s": h.sim_time_ns as f64 * 1e-9,
            "frame_seq": h.trace.frame_seq,
            "status": o.status().map(|s| format!("{s:?}")).unwrap_or_else(|| o.status.to_string()),
            "operator": self.operator_name(o),
            "index": o.operator_index,
            "args": args,
            "plan_epoch": o.plan_epoch,
        });
        serde_json::to_vec(&json).expect("JSON values serialize")
    }
}
