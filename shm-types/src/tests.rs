//! Layout tests: every wire type's size, alignment, type name and field offsets are pinned
//! here, and the table in `shm-types/README.md` is checked against them, so a C or Python
//! reader can trust the README. After a deliberate layout change, run
//! `UPDATE_LAYOUT_TABLE=1 cargo test -p shm-types` to rewrite the table.

use super::*;
use core::mem::{align_of, offset_of, size_of};
use iceoryx2::prelude::ZeroCopySend;

struct Field {
    name: &'static str,
    offset: usize,
    size: usize,
}

struct Layout {
    rust_name: &'static str,
    type_name: &'static str,
    size: usize,
    align: usize,
    fields: Vec<Field>,
}

/// Size of a field, from a projection closure (no value of `T` needed).
const fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    size_of::<F>()
}

macro_rules! pinned {
    ($t:ty, size = $size:expr, align = $align:expr, { $($field:ident @ $off:expr),* $(,)? }) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), $align, "alignment of {}", stringify!($t));
        let mut fields = Vec::new();
        let mut covered = 0;
        $(
            assert_eq!(offset_of!($t, $field), $off, "offset of {}.{}", stringify!($t), stringify!($field));
            let size = field_size(|v: &$t| &v.$field);
            assert_eq!($off, covered, "hidden padding before {}.{}", stringify!($t), stringify!($field));
            covered += size;
            fields.push(Field { name: stringify!($field), offset: $off, size });
        )*
        assert_eq!(covered, $size, "hidden tail padding in {}", stringify!($t));
        Layout {
            rust_name: stringify!($t),
            // SAFETY: type_name() is unsafe only because implementors promise its value
            // names the layout; it is a plain string here.
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: $size,
            align: $align,
            fields,
        }
    }};
}

fn all_layouts() -> Vec<Layout> {
    vec![
        pinned!(Trace, size = 40, align = 8, {
            frame_seq @ 0, frame_capture_ns @ 8, disturbance_id @ 16,
            disturbance_applied_ns @ 24, sim_tick @ 32,
        }),
        pinned!(Header, size = 64, align = 8, {
            seq @ 0, publish_ns @ 8, sim_time_ns @ 16, trace @ 24,
        }),
        pinned!(Pose, size = 56, align = 8, { position_m @ 0, orientation_xyzw @ 24 }),
        pinned!(ImageHeader, size = 80, align = 8, {
            header @ 0, width @ 64, height @ 68, encoding @ 72, row_stride_bytes @ 76,
        }),
        pinned!(JointState, size = 280, align = 8, {
            header @ 0, position @ 64, velocity @ 136, effort @ 208,
        }),
        pinned!(JointCommand, size = 208, align = 8, {
            header @ 0, position @ 64, velocity @ 136,
        }),
        pinned!(WorldTruth, size = 424, align = 8, {
            header @ 0, object_pose @ 64, handle_pose @ 288, tcp_pose @ 344,
            drawer_opening_m @ 400, gripper_opening_m @ 408, object_count @ 416,
            attached_object @ 420,
        }),
        pinned!(PredicateState, size = 608, align = 8, {
            header @ 0, domain_hash @ 64, truth @ 72, probability @ 88, count @ 600,
            compute_us @ 604,
        }),
        pinned!(OperatorCommand, size = 112, align = 8, {
            header @ 0, domain_hash @ 64, plan_epoch @ 72, operator_index @ 80, status @ 84,
            args @ 88, arg_count @ 104, reserved @ 108,
        }),
        pinned!(Disturbance, size = 144, align = 8, {
            header @ 0, id @ 64, kind @ 72, object @ 76, pose @ 80, drawer_opening_m @ 136,
        }),
        pinned!(EpisodeControl, size = 152, align = 8, {
            header @ 0, episode @ 64, seed @ 72, command @ 80, task_len @ 84, task @ 88,
        }),
        pinned!(SwapRequest, size = 4120, align = 4, {
            role_len @ 0, command_len @ 4, role @ 8, command @ 24,
        }),
        pinned!(SwapAnswer, size = 520, align = 4, {
            accepted @ 0, message_len @ 4, message @ 8,
        }),
    ]
}

fn render_table(layouts: &[Layout]) -> String {
    let mut out = String::from("| type | type name | size | align | field | offset | bytes |\n");
    out.push_str("|---|---|---|---|---|---|---|\n");
    for l in layouts {
        for (i, f) in l.fields.iter().enumerate() {
            if i == 0 {
                out.push_str(&format!(
                    "| `{}` | `{}` | {} | {} ",
                    l.rust_name, l.type_name, l.size, l.align
                ));
            } else {
                out.push_str("| | | | ");
            }
            out.push_str(&format!("| `{}` | {} | {} |\n", f.name, f.offset, f.size));
        }
    }
    out
}

const BEGIN: &str = "<!-- layout-table:begin -->\n";
const END: &str = "<!-- layout-table:end -->";

#[test]
fn layouts_are_pinned_and_documented() {
    let table = render_table(&all_layouts());
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/README.md");
    let readme = std::fs::read_to_string(path).expect("shm-types/README.md exists");
    let (head, rest) = readme
        .split_once(BEGIN)
        .expect("README has the begin marker");
    let (documented, tail) = rest.split_once(END).expect("README has the end marker");
    if documented != table {
        if std::env::var_os("UPDATE_LAYOUT_TABLE").is_some() {
            std::fs::write(path, format!("{head}{BEGIN}{table}{END}{tail}")).unwrap();
        } else {
            panic!(
                "shm-types/README.md's layout table is out of date; rerun with \
                 UPDATE_LAYOUT_TABLE=1 after checking the change. Expected:\n{table}"
            );
        }
    }
}

#[test]
fn type_names_carry_the_contract_version() {
    for l in all_layouts() {
        assert!(
            l.type_name
                .starts_with(&format!("dpdl::v{CONTRACT_VERSION}::")),
            "{} has type name {}",
            l.rust_name,
            l.type_name
        );
    }
}

#[test]
fn service_names_follow_the_prefix() {
    assert_eq!(
        service::name("dpdl", service::CAMERA_RGB),
        "dpdl/camera/rgb"
    );
    assert_eq!(
        service::name("run7/", service::JOINT_COMMAND),
        "run7/robot/joint_command"
    );
    let mut unique = service::ALL.to_vec();
    unique.sort();
    unique.dedup();
    assert_eq!(
        unique.len(),
        service::ALL.len(),
        "service names are distinct"
    );
}

#[test]
fn wire_enums_round_trip_and_reject_unknown_values() {
    for e in [
        ImageEncoding::Rgb8,
        ImageEncoding::DepthF32M,
        ImageEncoding::SegU8,
        ImageEncoding::SegU16,
    ] {
        assert_eq!(ImageEncoding::from_wire(e as u32), Some(e));
    }
    assert_eq!(ImageEncoding::from_wire(0), None);
    assert_eq!(OperatorStatus::from_wire(4), None);
    assert_eq!(DisturbanceKind::from_wire(0), None);
    assert_eq!(EpisodeCommand::from_wire(99), None);
    let h = ImageHeader::packed(640, 480, ImageEncoding::Rgb8);
    assert_eq!(h.row_stride_bytes, 1920);
    assert_eq!(h.payload_len(), 640 * 480 * 3);
}

#[test]
fn predicate_bits_are_addressed_by_index() {
    let mut p = PredicateState {
        count: 100,
        ..Default::default()
    };
    p.set(0, true);
    p.set(63, true);
    p.set(64, true);
    p.set(99, true);
    assert!(p.get(0) && p.get(63) && p.get(64) && p.get(99));
    assert!(!p.get(1) && !p.get(65));
    assert_eq!(p.truth, [1 | (1 << 63), 1 | (1 << 35)]);
    p.set(63, false);
    assert!(!p.get(63));
    p.set(120, true);
    assert!(!p.get(120), "bits beyond count read as false");
}

#[test]
fn episode_task_names_are_bounded() {
    let c = EpisodeControl::new(EpisodeCommand::Reset, 3, 42, "put-away-both").unwrap();
    assert_eq!(c.task(), Some("put-away-both"));
    assert_eq!(c.command(), Some(EpisodeCommand::Reset));
    assert!(EpisodeControl::new(EpisodeCommand::Reset, 0, 0, &"x".repeat(65)).is_none());
    let mut bad = c;
    bad.task_len = 200;
    assert_eq!(bad.task(), None);
}

#[test]
fn predicate_states_are_taken_whole_or_refused() {
    let mut p = PredicateState {
        domain_hash: 42,
        count: 3,
        ..Default::default()
    };
    p.probability[..3].copy_from_slice(&[0.0, 0.5, 1.0]);
    assert_eq!(p.checked(42, 3), Ok(&[0.0, 0.5, 1.0][..]));
    assert_eq!(
        p.checked(43, 3),
        Err(PredicateRefusal::OtherTable { hash: 42, count: 3 })
    );
    assert!(p.checked(42, 4).is_err());
    // A count beyond the wire's capacity never indexes past it.
    let mut huge = p;
    huge.count = u32::MAX;
    assert!(huge.checked(42, u32::MAX as usize).is_err());
    for bad in [f32::NAN, -0.1, 1.5, f32::INFINITY, f32::NEG_INFINITY] {
        let mut q = p;
        q.probability[1] = bad;
        match q.checked(42, 3) {
            Err(PredicateRefusal::BadProbability { index: 1, value }) => {
                assert!(value.is_nan() == bad.is_nan() && (bad.is_nan() || value == bad))
            }
            other => panic!("{bad}: {other:?}"),
        }
        assert!(
            q.checked(42, 3)
                .unwrap_err()
                .to_string()
                .contains("predicate 1")
        );
    }
}

#[test]
fn operator_commands_name_an_operator_of_the_table_or_are_refused() {
    let running = OperatorCommand {
        domain_hash: 7,
        status: OperatorStatus::Running as u32,
        operator_index: 2,
        ..Default::default()
    };
    assert_eq!(
        running.checked(7, 3),
        Ok((OperatorStatus::Running, Some(2)))
    );
    let idle = OperatorCommand {
        domain_hash: 7,
        ..Default::default()
    };
    assert_eq!(idle.checked(7, 3), Ok((OperatorStatus::Idle, None)));
    assert_eq!(
        running.checked(8, 3),
        Err(OperatorRefusal::OtherTable { hash: 7 })
    );
    assert_eq!(
        running.checked(7, 2),
        Err(OperatorRefusal::NoSuchOperator { index: 2, ops: 2 })
    );
    let mut none = running;
    none.operator_index = NO_OPERATOR;
    assert!(none.checked(7, 3).is_err());
    let mut unknown = running;
    unknown.status = 99;
    assert_eq!(
        unknown.checked(7, 3),
        Err(OperatorRefusal::UnknownStatus(99))
    );
    let mut args = idle;
    args.arg_count = MAX_OPERATOR_ARGS as u32 + 1;
    assert!(
        args.checked(7, 3)
            .unwrap_err()
            .to_string()
            .contains("arguments")
    );
}

#[test]
fn every_service_has_one_topic_with_its_delivery() {
    use crate::{Delivery, topic};
    let names = [
        topic::CAMERA_RGB.name(),
        topic::CAMERA_DEPTH.name(),
        topic::CAMERA_SEG.name(),
        topic::JOINT_STATE.name(),
        topic::JOINT_COMMAND.name(),
        topic::WORLD_TRUTH.name(),
        topic::PREDICATES.name(),
        topic::OPERATOR.name(),
        topic::DISTURBANCE.name(),
        topic::EPISODE.name(),
    ];
    assert_eq!(names, service::ALL);
    let listed: Vec<&str> = topic::DELIVERIES.iter().map(|(n, _)| *n).collect();
    assert_eq!(listed, service::ALL);
    assert_eq!(
        topic::delivery_of(service::CAMERA_RGB),
        Some(Delivery::Stream)
    );
    assert_eq!(topic::delivery_of(service::OPERATOR), Some(Delivery::State));
    assert_eq!(topic::delivery_of("camera/rgbx"), None);
    // State topics serve late joiners: what a reader needs at once to act on.
    for (state, name) in [
        (topic::JOINT_STATE.delivery(), "joint state"),
        (topic::WORLD_TRUTH.delivery(), "world truth"),
        (topic::PREDICATES.delivery(), "predicates"),
        (topic::OPERATOR.delivery(), "operator"),
    ] {
        assert_eq!(state, Delivery::State, "{name}");
    }
    for d in [
        topic::CAMERA_RGB.delivery(),
        topic::JOINT_COMMAND.delivery(),
        topic::DISTURBANCE.delivery(),
        topic::EPISODE.delivery(),
    ] {
        assert_eq!(d, Delivery::Stream);
    }
}

#[test]
fn a_swap_request_carries_its_words_and_refuses_what_does_not_fit() {
    use crate::{SWAP_COMMAND_LEN, SwapAnswer, SwapRequest};
    let words: Vec<String> = ["my-perception", "--prefix", "{prefix}", ""]
        .map(String::from)
        .to_vec();
    let r = SwapRequest::new("perception", &words).unwrap();
    assert_eq!(r.role(), Some("perception"));
    assert_eq!(r.words(), Some(words));
    assert!(SwapRequest::new("a-role-name-too-long", &[]).is_none());
    assert!(SwapRequest::new("sim", &["x".repeat(SWAP_COMMAND_LEN)]).is_none());
    assert!(SwapRequest::new("sim", &["a\0b".into()]).is_none());
    // A foreign writer's lengths are checked, not trusted.
    let mut bad = SwapRequest::new("sim", &["x".into()]).unwrap();
    bad.command_len = u32::MAX;
    assert_eq!(bad.words(), None);
    bad.command_len = 1; // "x" without its NUL
    assert_eq!(bad.words(), None);
    bad.role_len = 99;
    assert_eq!(bad.role(), None);
    let a = SwapAnswer::new(false, &"é".repeat(400));
    assert_eq!(a.message().chars().count(), 256);
    assert_eq!(SwapAnswer::new(true, "ok").message(), "ok");
}
