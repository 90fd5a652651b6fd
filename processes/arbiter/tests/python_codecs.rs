//! The Python mirror of the codec layer (`examples/python/dpdl_wire.py`) against the Rust
//! one: the same inputs encode to the same bytes, and what one side encodes the other
//! decodes to the same values, refusals included. The operator table comes from
//! `dpdl-arbiter facts`, as a process outside this workspace would take it.

use dpdl_codec::{OperatorTable, predicate_state};
use dpdl_dataset::{from_wire_bytes, wire_bytes};
use dpdl_disturb::{Resolved, wire};
use dpdl_symbolic::{Choice, ChoiceKind, TaskWorld};
use dpdl_test_support::{printed, python, root};
use glam::{DAffine3, DQuat, DVec3};
use serde_json::{Value, json};
use shm_types::{
    Disturbance, ImageEncoding, ImageHeader, OperatorCommand, OperatorStatus, PredicateState,
};
use std::process::Command;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex<T: shm_types::Message>(text: &Value) -> T {
    let text = text.as_str().expect("hex text");
    let bytes: Vec<u8> = (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
        .collect();
    from_wire_bytes(&bytes).expect("the type's size")
}

/// What the Rust codecs encoded, and what they were given (the cases for Python).
struct Rust {
    table: OperatorTable,
    predicates: PredicateState,
    commands: Vec<OperatorCommand>,
    received: Vec<OperatorCommand>,
    disturbances: Vec<Disturbance>,
    refused_disturbances: [Disturbance; 2],
}

/// One disturbance of each kind as Rust encodes it, two Rust refuses (an orientation that
/// is no unit quaternion, an unknown kind), and the inputs of the first three for Python.
fn disturbances() -> (Vec<Disturbance>, [Disturbance; 2], Value) {
    let pose = DAffine3::from_rotation_translation(
        DQuat::from_rotation_z(0.7),
        DVec3::new(0.5, -0.2, 0.9),
    );
    let resolved = [
        Resolved::Teleport(1, pose),
        Resolved::SetDrawer(0.12),
        Resolved::Drop,
    ];
    let disturbances: Vec<Disturbance> = resolved
        .iter()
        .enumerate()
        .map(|(i, r)| wire::encode(10 + i as u64, r))
        .collect();
    let mut not_unit = disturbances[0];
    not_unit.pose.orientation_xyzw = [0.0, 0.0, 0.0, 2.0];
    let mut unknown = disturbances[2];
    unknown.kind = 99;
    let (_, q, t) = pose.to_scale_rotation_translation();
    let inputs = json!([
        {"id": 10, "teleport": [1, t.to_array(), q.to_array()]},
        {"id": 11, "set_drawer_m": 0.12},
        {"id": 12, "drop": true},
    ]);
    (disturbances, [not_unit, unknown], inputs)
}

/// The messages the Rust codecs make of the cases, and the cases for Python.
fn in_rust(task: &str, table_json: Value) -> (Rust, Value) {
    let domain = root().join("config/domain/kitchen.pddl");
    let ground = TaskWorld::load(&domain, &root().join("config/tasks"), task)
        .unwrap()
        .ground;
    let table = OperatorTable::new(&ground);
    // An operator with object arguments, to see them numbered alike.
    let with_args = ground.ops.iter().position(|o| o.args.len() == 1).unwrap();

    let mut frame = ImageHeader::packed(256, 256, ImageEncoding::Rgb8);
    frame.header.seq = 41;
    frame.header.sim_time_ns = 1_234_000_000;
    frame.header.trace.disturbance_id = 7;
    let probs: Vec<f32> = (0..ground.facts.len())
        .map(|i| (i % 5) as f32 / 4.0)
        .collect();
    let predicates = predicate_state(table.hash(), &probs, 321, &frame);

    let choices = [
        (ChoiceKind::Idle, 0),
        (ChoiceKind::Run(with_args), 3),
        (ChoiceKind::GoalReached, 4),
        (ChoiceKind::NoPlan, 5),
    ];
    let commands: Vec<OperatorCommand> = choices
        .iter()
        .map(|&(kind, epoch)| table.encode(Choice { kind, epoch }, Default::default()))
        .collect();
    let mut other_table = commands[1];
    other_table.domain_hash ^= 1;
    let mut bad_status = commands[0];
    bad_status.status = 9;
    let mut beyond = commands[1];
    beyond.operator_index = ground.ops.len() as u32;
    let received = [commands.clone(), vec![other_table, bad_status, beyond]].concat();

    let (disturbances, [not_unit, unknown], disturbance_inputs) = disturbances();
    let sent_disturbances: Vec<String> = [disturbances.clone(), vec![not_unit, unknown]]
        .concat()
        .iter()
        .map(|d| hex(wire_bytes(d)))
        .collect();
    let cases = json!({
        "table": table_json,
        "frame": hex(wire_bytes(&frame)),
        "probs": probs,
        "compute_us": 321,
        "choices": [
            {"status": OperatorStatus::Idle as u32, "index": null, "epoch": 0},
            {"status": OperatorStatus::Running as u32, "index": with_args, "epoch": 3},
            {"status": OperatorStatus::GoalReached as u32, "index": null, "epoch": 4},
            {"status": OperatorStatus::NoPlan as u32, "index": null, "epoch": 5},
        ],
        "commands": received.iter().map(|c| hex(wire_bytes(c))).collect::<Vec<_>>(),
        "disturbance_inputs": disturbance_inputs,
        "disturbance_bytes": sent_disturbances,
    });
    let rust = Rust {
        table,
        predicates,
        commands,
        received,
        disturbances,
        refused_disturbances: [not_unit, unknown],
    };
    (rust, cases)
}

/// Python's encodings of the cases and its decodings of Rust's messages.
fn in_python(python: &str, cases: &Value) -> Value {
    let file = std::env::temp_dir().join(format!("dpdl-codecs-{}.json", std::process::id()));
    std::fs::write(&file, cases.to_string()).unwrap();
    let out = Command::new(python)
        .arg(root().join("tests/python/codec_check.py"))
        .arg(&file)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&file);
    assert!(out.status.success(), "{}", printed(&out));
    let py: Value = serde_json::from_slice(&out.stdout).unwrap();
    py
}

#[test]
fn the_python_codecs_encode_and_decode_as_the_rust_ones_do() {
    let Some(python) = python() else {
        eprintln!("skipped: no Python with the iceoryx2 and numpy packages (set DPDL_PYTHON)");
        return;
    };
    let task = "put-away-both";
    let out = Command::new(env!("CARGO_BIN_EXE_dpdl-arbiter"))
        .current_dir(root())
        .args(["facts", "--task", task])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", printed(&out));
    let (rust, cases) = in_rust(task, serde_json::from_slice(&out.stdout).unwrap());
    let py = in_python(&python, &cases);

    // Python encodes what Rust encodes, byte for byte.
    let py_predicates: PredicateState = unhex(&py["predicates"]);
    assert_eq!(wire_bytes(&py_predicates), wire_bytes(&rust.predicates));
    for (mine, theirs) in rust.commands.iter().zip(py["commands"].as_array().unwrap()) {
        assert_eq!(
            wire_bytes(&unhex::<OperatorCommand>(theirs)),
            wire_bytes(mine)
        );
    }
    for (mine, theirs) in rust
        .disturbances
        .iter()
        .zip(py["disturbances"].as_array().unwrap())
    {
        assert_eq!(wire_bytes(&unhex::<Disturbance>(theirs)), wire_bytes(mine));
    }
    // Python decodes what Rust encodes, and refuses what Rust refuses.
    let decoded = py["decoded_commands"].as_array().unwrap();
    for (cmd, theirs) in rust.received.iter().zip(decoded) {
        match rust.table.decode(cmd) {
            Ok(d) => {
                assert_eq!(theirs["status"], d.status as u32, "{theirs}");
                assert_eq!(theirs["index"], json!(d.index), "{theirs}");
                assert_eq!(
                    theirs["name"],
                    json!(d.op.map(|o| o.name.clone())),
                    "{theirs}"
                );
            }
            Err(why) => assert!(
                theirs.get("refused").is_some(),
                "{why}: python took {theirs}"
            ),
        }
    }
    assert_eq!(decoded.len(), 7);
    let decoded = py["decoded_disturbances"].as_array().unwrap();
    assert_eq!(decoded[0][0], "teleport");
    assert_eq!(decoded[0][1], 1);
    assert_eq!(decoded[1], json!(["set-drawer", 0.12]));
    assert_eq!(decoded[2], json!(["drop"]));
    for (d, theirs) in rust.refused_disturbances.iter().zip(&decoded[3..]) {
        assert!(wire::decode(d).is_err());
        assert!(theirs.get("refused").is_some(), "python took {theirs}");
    }
}
