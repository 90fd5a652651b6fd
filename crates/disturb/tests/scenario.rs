//! Scenarios: the shipped ones load, events fire once, in order, on their triggers.

use dpdl_disturb::{Action, Resolved, Runner, Scenario, Target, Trigger};
use dpdl_kitchen::KitchenConfig;
use dpdl_test_support::root;

fn scene() -> KitchenConfig {
    KitchenConfig::load(root().join("config/kitchen.toml")).unwrap()
}

#[test]
fn the_shipped_scenarios_load() {
    let s = scene();
    let r = Scenario::load(root().join("config/scenarios/reactive-pick.toml"), &s).unwrap();
    assert_eq!(r.task, "pick-spam");
    assert_eq!(
        r.events[0].trigger,
        Trigger::Operator {
            name: "cage-obj".into(),
            args: vec!["potted_meat_can".into()],
            delay_s: 0.2
        }
    );
    assert_eq!(
        r.events[0].action,
        Action::Teleport {
            object: 1,
            to: Target::Random
        }
    );
    let z = Scenario::load(root().join("config/scenarios/zero-shot.toml"), &s).unwrap();
    assert_eq!(z.task, "put-away-both");
    assert_eq!(z.events.len(), 3);
    assert_eq!(z.events[1].action, Action::SetDrawer(0.0));
    assert_eq!(z.events[2].trigger, Trigger::AfterPrevious(0.0));
}

#[test]
fn events_fire_once_in_order_on_their_triggers() {
    let s = scene();
    let text = r#"
description = "test"
task = "pick-sugar"
[[event]]
when = "cage-obj sugar_box"
delay_s = 0.5
action = "drop"
[[event]]
after_previous_s = 1.0
action = "teleport"
object = "sugar_box"
to = [0.6, 0.1, 0.7834, 0.3]
[[event]]
sim_time_s = 0.1
action = "close-drawer"
"#;
    let scenario = Scenario::parse(text, "t.toml", &s).unwrap();
    let objects = s.sample(0).objects;
    let mut r = Runner::new(scenario, 1);
    let cage = ("cage-obj", &["sugar_box".to_string()][..]);
    let other = ("cage-obj", &["potted_meat_can".to_string()][..]);
    // The third event's time has passed, but it waits for the two before it.
    assert!(r.poll(&s, 0.2, Some(other), &objects).is_empty());
    assert!(r.poll(&s, 1.0, Some(cage), &objects).is_empty());
    assert!(r.poll(&s, 1.4, None, &objects).is_empty());
    assert_eq!(r.poll(&s, 1.5, None, &objects), vec![(0, Resolved::Drop)]);
    assert!(
        r.poll(&s, 2.4, Some(cage), &objects).is_empty(),
        "fires once"
    );
    let due = r.poll(&s, 2.5, None, &objects);
    assert_eq!(
        due.len(),
        2,
        "the teleport, then at once the overdue drawer"
    );
    assert!(
        matches!(due[0], (1, Resolved::Teleport(0, p)) if (p.translation.x - 0.6).abs() < 1e-12)
    );
    assert_eq!(due[1], (2, Resolved::SetDrawer(0.0)));
    assert!(r.done());
}

#[test]
fn bad_scenarios_name_the_file_and_the_problem() {
    let s = scene();
    let head = "description = \"x\"\ntask = \"pick-sugar\"\n";
    for (body, says) in [
        (
            "[[event]]\nsim_time_s = 1.0\naction = \"teleport\"\nobject = \"teapot\"\nto = \"random\"\n",
            "unknown object `teapot`",
        ),
        (
            "[[event]]\nsim_time_s = 1.0\naction = \"teleport\"\nobject = \"sugar_box\"\nto = [9.0, 0.0, 0.8]\n",
            "not over the counter",
        ),
        ("[[event]]\naction = \"drop\"\n", "exactly one of"),
        (
            "[[event]]\nafter_previous_s = 1.0\naction = \"drop\"\n",
            "exactly one of",
        ),
        (
            "[[event]]\nsim_time_s = 1.0\naction = \"drop\"\ncolour = \"red\"\n",
            "unknown field `colour`",
        ),
    ] {
        let err = Scenario::parse(&format!("{head}{body}"), "bad.toml", &s)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.toml") && err.contains(says), "{err}");
    }
}

#[test]
fn a_disturbance_from_the_wire_is_checked_before_it_is_applied() {
    use dpdl_disturb::check_resolved;
    use glam::{DAffine3, DQuat, DVec3};
    let scene = scene();
    let on_counter = DVec3::new(
        scene.counter.center_m[0],
        scene.counter.center_m[1],
        scene.counter_top_m() + scene.objects[0].size_m[2] / 2.0 + 0.01,
    );
    let pose = |at: DVec3| DAffine3::from_rotation_translation(DQuat::IDENTITY, at);
    assert!(check_resolved(&scene, &Resolved::Teleport(0, pose(on_counter)), "t").is_ok());
    let slot = Resolved::Teleport(scene.objects.len(), pose(on_counter));
    assert!(
        check_resolved(&scene, &slot, "t")
            .unwrap_err()
            .to_string()
            .contains("object slot")
    );
    let far = Resolved::Teleport(0, pose(DVec3::new(1e3, 0.0, 1.0)));
    assert!(check_resolved(&scene, &far, "t").is_err());
    let nan = Resolved::Teleport(0, pose(DVec3::NAN));
    assert!(
        check_resolved(&scene, &nan, "t")
            .unwrap_err()
            .to_string()
            .contains("not finite")
    );
    let travel = scene.drawer.travel_m;
    for ok in [0.0, travel / 2.0, travel] {
        assert!(
            check_resolved(&scene, &Resolved::SetDrawer(ok), "t").is_ok(),
            "{ok}"
        );
    }
    for bad in [-0.01, travel + 0.01, f64::NAN, f64::INFINITY, 1e9] {
        assert!(
            check_resolved(&scene, &Resolved::SetDrawer(bad), "t").is_err(),
            "{bad}"
        );
    }
    assert!(check_resolved(&scene, &Resolved::Drop, "t").is_ok());
}
