//! Object permanence for a learned perception: an object the camera does not see is where
//! it was last seen.
//!
//! The V-TCN looks 0.6 s back. When the arm parks in front of the drawer it hides the
//! objects on the counter for seconds; the network's belief in where they are then drifts
//! (`obj-on-counter` and `obj-in-drawer` both near 0.5, or a false `obj-in-drawer` that
//! reads as the goal), and since the parked arm gives it the same frames over and over,
//! the drift never ends. Found on evaluation scenes of put-away-spam and put-away-both
//! (README, "The learned perception"). So, per object: while the network sees it
//! (`obj-detected`) or it is held (`attached`), its state facts pass through and are
//! remembered; while neither, the remembered ones are published instead. A new episode
//! (sim time going back) forgets everything. It reads only the network's own outputs: no
//! world truth.

/// The predicates that say where an object is (its state, not the arm's relation to it).
/// The arm's relations (`arm-near ?o`, `arm-around ?o`) are not held: caging hides the
/// object behind the fingers, and exactly then they must follow the frames.
pub const OBJECT_STATE_PREDICATES: [&str; 4] = [
    "obj-on-counter",
    "obj-in-drawer",
    "obj-over-drawer",
    "obj-clear-above-counter",
];

/// Probability from which `obj-detected` / `attached` count as true.
const HOLDS: f32 = 0.5;

/// One object's facts, as indices into the wire order.
#[derive(Debug, Clone)]
struct Remembered {
    detected: usize,
    attached: Option<usize>,
    state: Vec<usize>,
    /// The state facts' probabilities when the object was last seen or held ...
    memory: Vec<f32>,
    /// ... once there is such a frame in this episode.
    remembered: bool,
}

/// Keeps each unseen object where it was last seen (module docs).
#[derive(Debug, Clone)]
pub struct ObjectPermanence {
    objects: Vec<Remembered>,
    last_sim_time_ns: Option<u64>,
}

impl ObjectPermanence {
    /// For ground facts `facts` in wire order (predicate name, arguments): every object
    /// that has an `(obj-detected ?o)` fact is kept.
    pub fn new(facts: &[(String, Vec<String>)]) -> Self {
        let find = |pred: &str, obj: &str| {
            facts
                .iter()
                .position(|(p, a)| p == pred && a.len() == 1 && a[0] == obj)
        };
        let objects = facts
            .iter()
            .enumerate()
            .filter(|(_, (p, a))| p == "obj-detected" && a.len() == 1)
            .map(|(detected, (_, a))| {
                let state: Vec<usize> = OBJECT_STATE_PREDICATES
                    .iter()
                    .filter_map(|p| find(p, &a[0]))
                    .collect();
                Remembered {
                    detected,
                    attached: find("attached", &a[0]),
                    memory: vec![0.0; state.len()],
                    state,
                    remembered: false,
                }
            })
            .collect();
        Self {
            objects,
            last_sim_time_ns: None,
        }
    }

    /// How many objects are kept.
    pub fn objects(&self) -> usize {
        self.objects.len()
    }

    /// Applies permanence to one frame's probabilities `p` (wire order), frames in order.
    /// The first frame of an episode is remembered whatever it shows (an object that
    /// starts in the shut drawer is never seen before the drawer opens).
    pub fn apply(&mut self, sim_time_ns: u64, p: &mut [f32]) {
        if self.last_sim_time_ns.is_some_and(|t| sim_time_ns < t) {
            for o in &mut self.objects {
                o.remembered = false;
            }
        }
        self.last_sim_time_ns = Some(sim_time_ns);
        let at = |p: &[f32], i: usize| p.get(i).copied().unwrap_or(0.0);
        for o in &mut self.objects {
            let seen = at(p, o.detected) >= HOLDS;
            let held = o.attached.is_some_and(|a| at(p, a) >= HOLDS);
            if seen || held || !o.remembered {
                for (m, &i) in o.memory.iter_mut().zip(&o.state) {
                    *m = at(p, i);
                }
                o.remembered = true;
            } else {
                for (&i, &v) in o.state.iter().zip(&o.memory) {
                    if let Some(slot) = p.get_mut(i) {
                        *slot = v;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts() -> Vec<(String, Vec<String>)> {
        [
            ("arm-free", vec![]),
            ("obj-detected", vec!["can"]),
            ("attached", vec!["can"]),
            ("obj-on-counter", vec!["can"]),
            ("obj-in-drawer", vec!["can"]),
            ("arm-near", vec!["can"]),
            ("obj-detected", vec!["box"]),
            ("obj-in-drawer", vec!["box"]),
        ]
        .into_iter()
        .map(|(p, a)| (p.to_string(), a.into_iter().map(String::from).collect()))
        .collect()
    }

    // Indices into `facts()`.
    const CAN_SEEN: usize = 1;
    const CAN_HELD: usize = 2;
    const CAN_ON_COUNTER: usize = 3;
    const CAN_IN_DRAWER: usize = 4;
    const CAN_NEAR: usize = 5;
    const BOX_IN_DRAWER: usize = 7;

    #[test]
    fn an_unseen_object_stays_where_it_was_seen_and_arm_relations_follow_the_frame() {
        let mut k = ObjectPermanence::new(&facts());
        assert_eq!(k.objects(), 2);
        let mut seen = [1.0, 1.0, 0.0, 0.95, 0.02, 0.1, 0.0, 1.0];
        k.apply(0, &mut seen);
        assert_eq!(seen[CAN_ON_COUNTER], 0.95, "a seen object passes through");
        // Hidden behind the arm: the network drifts towards "in the drawer".
        let mut hidden = [1.0, 0.02, 0.0, 0.4, 0.72, 0.8, 0.0, 0.6];
        k.apply(200_000_000, &mut hidden);
        assert_eq!(hidden[CAN_ON_COUNTER], 0.95);
        assert_eq!(hidden[CAN_IN_DRAWER], 0.02);
        assert_eq!(hidden[CAN_NEAR], 0.8, "the arm's relation is not held");
        // The box was never seen: its first frame is what is remembered.
        assert_eq!(hidden[BOX_IN_DRAWER], 1.0);
    }

    #[test]
    fn a_held_object_follows_the_frames_and_is_remembered_where_it_was_let_go() {
        let mut k = ObjectPermanence::new(&facts());
        k.apply(0, &mut [1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        // Carried into the drawer out of sight: held, so the frames count.
        let mut carried = [0.0, 0.1, 0.9, 0.0, 0.9, 1.0, 0.0, 1.0];
        k.apply(1_000_000_000, &mut carried);
        assert_eq!(carried[CAN_IN_DRAWER], 0.9);
        // Let go, unseen: it stays in the drawer.
        let mut gone = [1.0, 0.1, 0.1, 0.5, 0.5, 0.0, 0.0, 1.0];
        k.apply(1_200_000_000, &mut gone);
        assert_eq!(
            (gone[CAN_ON_COUNTER], gone[CAN_IN_DRAWER]),
            (0.0, 0.9),
            "{gone:?}"
        );
        assert_eq!(gone[CAN_HELD], 0.1);
        // Seen again on the counter (teleported): the frame wins at once.
        let mut back = [1.0, 0.9, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        k.apply(1_400_000_000, &mut back);
        assert_eq!(back[CAN_SEEN], 0.9);
        assert_eq!(back[CAN_ON_COUNTER], 1.0);
    }

    #[test]
    fn a_new_episode_forgets() {
        let mut k = ObjectPermanence::new(&facts());
        k.apply(5_000_000_000, &mut [1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        // Sim time back at 0: a new episode, whose first frame is taken as it is.
        let mut first = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        k.apply(0, &mut first);
        assert_eq!((first[CAN_ON_COUNTER], first[CAN_IN_DRAWER]), (0.0, 1.0));
    }
}
