//! The fingers' gap bounds what a learned perception may read about the objects.
//!
//! After the can is teleported out of the closing fingers (the paper's reactivity test) the
//! fingers shut on nothing, and the V-TCN, which has seen few such frames, can keep
//! reading the can as caged, or the sugar box as held: the arbiter then waits in
//! `grasp-obj` for good, or cycles `grasp-obj` / `release-obj` (a fine-tuned model's
//! failures on probe seeds 2,000,000+, README, "The learned perception"). But the joint state says what no frame has to: the
//! ground-truth `arm-around ?o` needs the object's half-extent across the fingers within
//! half the gap plus `around_slack_m` (`KitchenConfig::holds`), and a held object keeps the
//! fingers at least that far apart. So below `2 * (smallest half side - around_slack_m)`
//! neither `arm-around ?o` nor `attached ?o` can hold, and once no object can, `arm-free`
//! is as likely as the handle's not being held. It reads the joint state only: no world
//! truth. The handle is thin enough to be caged by shut fingers and is left alone.

use crate::{Fact, KitchenConfig, Thing};

/// One object's facts, as indices into the wire order, and its gap bound.
#[derive(Debug, Clone)]
struct ObjectGap {
    /// Below this gap the object can be neither caged nor held, m.
    min_gap_m: f64,
    around: Option<usize>,
    attached: Option<usize>,
}

/// Clears an object's cage and hold when the fingers are too close to have it between them
/// (module docs).
#[derive(Debug, Clone)]
pub struct GripGap {
    objects: Vec<ObjectGap>,
    arm_free: Option<usize>,
    handle_attached: Option<usize>,
}

impl GripGap {
    /// For the kitchen `scene` and ground facts `facts` in wire order (predicate name,
    /// arguments).
    pub fn new(scene: &KitchenConfig, facts: &[(String, Vec<String>)]) -> Self {
        // Resolved by the kitchen's own names (`KitchenConfig::fact`), as the oracle does.
        let resolved: Vec<Option<Fact>> = (facts.iter())
            .map(|(p, a)| scene.fact(p, &a.iter().map(String::as_str).collect::<Vec<_>>()))
            .collect();
        let find = |f: Fact| resolved.iter().position(|r| *r == Some(f));
        let slack = scene.predicates.around_slack_m;
        let objects = (scene.objects.iter().enumerate())
            .map(|(i, o)| {
                let half = o.size_m.iter().copied().fold(f64::INFINITY, f64::min) / 2.0;
                ObjectGap {
                    min_gap_m: 2.0 * (half - slack),
                    around: find(Fact::ArmAround(Thing::Object(i))),
                    attached: find(Fact::Attached(Thing::Object(i))),
                }
            })
            .collect();
        Self {
            objects,
            arm_free: find(Fact::ArmFree),
            handle_attached: find(Fact::Attached(Thing::Handle)),
        }
    }

    /// The gap below which no object of the scene can be caged or held, m (0 if one of
    /// them can be at any gap).
    pub fn empty_below_m(&self) -> f64 {
        if self.objects.is_empty() {
            return 0.0;
        }
        (self.objects.iter())
            .map(|o| o.min_gap_m.max(0.0))
            .fold(f64::INFINITY, f64::min)
    }

    /// Applies the bound to one frame's probabilities `p` (wire order) for a gap of
    /// `gap_m` between the fingers (the two finger joints' sum). Returns whether it ruled
    /// out every object.
    pub fn apply(&self, gap_m: f64, p: &mut [f32]) -> bool {
        let mut all = !self.objects.is_empty();
        for o in &self.objects {
            if gap_m < o.min_gap_m {
                for i in [o.around, o.attached].into_iter().flatten() {
                    if let Some(slot) = p.get_mut(i) {
                        *slot = 0.0;
                    }
                }
            } else {
                all = false;
            }
        }
        if all && let Some(free) = self.arm_free {
            let handle_held = self.handle_attached.and_then(|i| p.get(i).copied());
            if let (Some(h), Some(slot)) = (handle_held, p.get_mut(free)) {
                *slot = slot.max(1.0 - h);
            }
        }
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> KitchenConfig {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        KitchenConfig::load(dir.join("../../config/kitchen.toml")).expect("the kitchen loads")
    }

    fn facts() -> Vec<(String, Vec<String>)> {
        [
            ("arm-free", vec![]),
            ("arm-around", vec!["sugar_box"]),
            ("arm-around", vec!["potted_meat_can"]),
            ("arm-around", vec!["drawer_handle"]),
            ("attached", vec!["sugar_box"]),
            ("attached", vec!["potted_meat_can"]),
            ("attached", vec!["drawer_handle"]),
        ]
        .into_iter()
        .map(|(p, a)| (p.to_string(), a.into_iter().map(String::from).collect()))
        .collect()
    }

    const FREE: usize = 0;
    const AROUND_BOX: usize = 1;
    const AROUND_CAN: usize = 2;
    const AROUND_HANDLE: usize = 3;
    const HELD_BOX: usize = 4;
    const HELD_CAN: usize = 5;
    const HELD_HANDLE: usize = 6;

    #[test]
    fn shut_fingers_hold_and_cage_no_object_but_may_cage_the_handle() {
        let rule = GripGap::new(&scene(), &facts());
        // The sugar box's narrow side, 39.1 mm, less twice the 10 mm slack.
        assert!(
            (rule.empty_below_m() - 0.0191).abs() < 1e-9,
            "{}",
            rule.empty_below_m()
        );
        let mut p = [0.1, 0.9, 0.95, 0.8, 0.7, 0.2, 0.05];
        assert!(rule.apply(0.0, &mut p));
        assert_eq!(p[AROUND_BOX], 0.0);
        assert_eq!(p[AROUND_CAN], 0.0);
        assert_eq!(p[HELD_BOX], 0.0);
        assert_eq!(p[HELD_CAN], 0.0);
        assert_eq!(
            p[AROUND_HANDLE], 0.8,
            "the thin handle fits between shut fingers"
        );
        assert_eq!(p[HELD_HANDLE], 0.05);
        assert!(
            (p[FREE] - 0.95).abs() < 1e-6,
            "free unless the handle is held: {}",
            p[FREE]
        );
    }

    #[test]
    fn a_gap_as_wide_as_an_object_leaves_its_facts_to_the_network() {
        let rule = GripGap::new(&scene(), &facts());
        // Between the box's bound (19.1 mm) and the can's (31.6 mm): the box may be held.
        let mut p = [0.1, 0.9, 0.95, 0.8, 0.7, 0.2, 0.05];
        assert!(!rule.apply(0.025, &mut p));
        assert_eq!((p[AROUND_BOX], p[HELD_BOX]), (0.9, 0.7));
        assert_eq!((p[AROUND_CAN], p[HELD_CAN]), (0.0, 0.0));
        assert_eq!(
            p[FREE], 0.1,
            "the box may be held: arm-free is the network's"
        );
        // Open fingers: nothing changes.
        let before = [0.1, 0.9, 0.95, 0.8, 0.7, 0.2, 0.05];
        let mut p = before;
        assert!(!rule.apply(0.08, &mut p));
        assert_eq!(p, before);
    }

    #[test]
    fn a_held_handle_keeps_the_arm_busy() {
        let rule = GripGap::new(&scene(), &facts());
        let mut p = [0.1, 0.0, 0.0, 0.9, 0.0, 0.0, 0.97];
        assert!(rule.apply(0.012, &mut p));
        assert!(p[FREE] < 0.11, "{}", p[FREE]);
    }
}
