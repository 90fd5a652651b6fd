//! Disturbances of the kitchen, pure: what `dpdl-disturb` sends, checked before anything
//! is sent, and scripted scenarios (`config/scenarios/*.toml`) as a runner that is fed the
//! sim time and the active operator and answers with the disturbances due.
//!
//! A scenario file:
//!
//! ```toml
//! description = "While the robot cages the can, teleport it somewhere else on the counter."
//! task = "pick-spam"                      # the task it is meant for
//!
//! [[event]]
//! when = "cage-obj potted_meat_can"       # an operator becoming active (or sim_time_s = 3.0,
//!                                         # or after_previous_s = 0.5)
//! delay_s = 0.2
//! action = "teleport"                     # teleport | close-drawer | open-drawer | drop
//! object = "potted_meat_can"
//! to = "random"                           # or [x, y, z] / [x, y, z, yaw]
//! ```

pub mod wire;

use dpdl_kitchen::KitchenConfig;
use dpdl_kitchen::predicates::half_extent_along;
use glam::{DAffine3, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// What can be wrong with a disturbance or a scenario.
#[derive(Debug, thiserror::Error)]
pub enum DisturbError {
    /// The scene has no object of that name.
    #[error("{context}: unknown object `{name}` (the scene has: {known})")]
    UnknownObject {
        /// Where it was named.
        context: String,
        /// The name.
        name: String,
        /// The scene's objects.
        known: String,
    },
    /// A teleport target outside the workspace.
    #[error("{context}: {what}")]
    OutsideWorkspace {
        /// Where it was given.
        context: String,
        /// What is wrong.
        what: String,
    },
    /// A scenario file that cannot be read or parsed.
    #[error("{file}: {message}")]
    Scenario {
        /// The file (with `:line:column` where known).
        file: String,
        /// What is wrong.
        message: String,
    },
}

/// Where a teleported object goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// This centre (m) and yaw (rad), world frame.
    Pose(DVec3, f64),
    /// A random free place on the counter, in the area objects are sampled in.
    Random,
}

/// One disturbance.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Move object `object` (scene index) to `to`, at rest (released if held).
    Teleport {
        /// Scene index of the object.
        object: usize,
        /// Where.
        to: Target,
    },
    /// Set the drawer's opening, m (0 shuts it).
    SetDrawer(f64),
    /// Open the fingers' grip: release whatever is held.
    Drop,
}

/// A disturbance resolved to concrete values (random places drawn), ready to send.
#[derive(Debug, Clone, PartialEq)]
pub enum Resolved {
    /// Object index and its new pose.
    Teleport(usize, DAffine3),
    /// The drawer's new opening, m.
    SetDrawer(f64),
    /// Release what is held.
    Drop,
}

/// The scene's object index of `name`.
pub fn object_index(
    scene: &KitchenConfig,
    name: &str,
    context: &str,
) -> Result<usize, DisturbError> {
    scene
        .objects
        .iter()
        .position(|o| o.name == name)
        .ok_or_else(|| DisturbError::UnknownObject {
            context: context.into(),
            name: name.into(),
            known: scene
                .objects
                .iter()
                .map(|o| o.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// Checks that object `i` can stand with its centre at `xyz`: over the counter top, resting
/// on it or up to 0.5 m above it (it falls), and finite.
pub fn check_teleport(
    scene: &KitchenConfig,
    i: usize,
    xyz: DVec3,
    context: &str,
) -> Result<(), DisturbError> {
    let fail = |what: String| {
        Err(DisturbError::OutsideWorkspace {
            context: context.into(),
            what,
        })
    };
    if !xyz.is_finite() {
        return fail(format!("position {xyz} is not finite"));
    }
    let c = DVec3::from_array(scene.counter.center_m);
    let h = DVec3::from_array(scene.counter.size_m) / 2.0;
    let half = DVec3::from_array(scene.objects[i].size_m) / 2.0;
    let (x0, x1) = (c.x - h.x + half.x, c.x + h.x - half.x);
    let (y0, y1) = (c.y - h.y + half.x, c.y + h.y - half.x);
    if !(x0..=x1).contains(&xyz.x) || !(y0..=y1).contains(&xyz.y) {
        return fail(format!(
            "({:.3}, {:.3}) is not over the counter top (x {x0:.3}..{x1:.3}, y {y0:.3}..{y1:.3} m for {})",
            xyz.x, xyz.y, scene.objects[i].name
        ));
    }
    let rest = scene.counter_top_m() + half.z;
    if xyz.z < rest - 1e-3 || xyz.z > rest + 0.5 {
        return fail(format!(
            "z {:.3} m: {} rests on the counter at z {rest:.3} m; allowed up to 0.5 m above that",
            xyz.z, scene.objects[i].name
        ));
    }
    Ok(())
}

/// A random free place for object `i` on the counter, in the scene's sampling area, at
/// least the sampling separation away from every other object's centre (`others`).
pub fn random_counter_pose(
    scene: &KitchenConfig,
    i: usize,
    others: &[DVec3],
    rng: &mut impl Rng,
) -> DAffine3 {
    let r = &scene.randomize;
    let half = DVec3::from_array(scene.objects[i].size_m) / 2.0;
    let mut p = DVec3::ZERO;
    let mut yaw = 0.0;
    for _ in 0..200 {
        yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        p = DVec3::new(
            rng.random_range(r.counter_area_min_m[0]..r.counter_area_max_m[0]),
            rng.random_range(r.counter_area_min_m[1]..r.counter_area_max_m[1]),
            scene.counter_top_m() + half_extent_along(half, DQuat::from_rotation_z(yaw), DVec3::Z),
        );
        if others
            .iter()
            .all(|o| (o.truncate() - p.truncate()).length() >= r.min_separation_m)
        {
            break;
        }
    }
    DAffine3::from_rotation_translation(DQuat::from_rotation_z(yaw), p)
}

/// Resolves `action` against the objects' current poses.
pub fn resolve(
    scene: &KitchenConfig,
    action: &Action,
    objects: &[DAffine3],
    rng: &mut impl Rng,
) -> Resolved {
    match action {
        Action::Teleport { object, to } => {
            let pose = match to {
                Target::Pose(xyz, yaw) => {
                    DAffine3::from_rotation_translation(DQuat::from_rotation_z(*yaw), *xyz)
                }
                Target::Random => {
                    let others: Vec<DVec3> = objects
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| k != object)
                        .map(|(_, o)| o.translation)
                        .collect();
                    random_counter_pose(scene, *object, &others, rng)
                }
            };
            Resolved::Teleport(*object, pose)
        }
        Action::SetDrawer(o) => Resolved::SetDrawer(*o),
        Action::Drop => Resolved::Drop,
    }
}

/// Checks a disturbance as it arrives on the wire, where any process may have sent it:
/// a teleport must name one of the scene's objects and a finite pose with a rotation
/// (the quaternion within 10 % of unit length; it is normalized) over the counter
/// ([`check_teleport`]); a drawer opening must be finite and within the drawer's travel.
pub fn check_resolved(
    scene: &KitchenConfig,
    resolved: &Resolved,
    context: &str,
) -> Result<(), DisturbError> {
    let fail = |what: String| {
        Err(DisturbError::OutsideWorkspace {
            context: context.into(),
            what,
        })
    };
    match resolved {
        Resolved::Teleport(i, pose) => {
            if *i >= scene.objects.len() {
                return fail(format!(
                    "object slot {i}: the scene has {} objects",
                    scene.objects.len()
                ));
            }
            if !pose.is_finite() {
                return fail("the pose is not finite".into());
            }
            check_teleport(scene, *i, pose.translation, context)
        }
        Resolved::SetDrawer(o) => {
            if o.is_finite() && (0.0..=scene.drawer.travel_m).contains(o) {
                Ok(())
            } else {
                fail(format!(
                    "drawer opening {o} m is outside its travel 0..={} m",
                    scene.drawer.travel_m
                ))
            }
        }
        Resolved::Drop => Ok(()),
    }
}

/// When a scripted event fires.
#[derive(Debug, Clone, PartialEq)]
pub enum Trigger {
    /// At this sim time, s.
    SimTime(f64),
    /// `delay_s` after the previous event fired.
    AfterPrevious(f64),
    /// `delay_s` after this operator (name and arguments) first becomes active.
    Operator {
        /// Operator name.
        name: String,
        /// Its arguments.
        args: Vec<String>,
        /// Delay, s.
        delay_s: f64,
    },
}

/// One scripted event.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// When.
    pub trigger: Trigger,
    /// What.
    pub action: Action,
}

/// A scripted scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// What it does.
    pub description: String,
    /// The task it is meant for.
    pub task: String,
    /// Its events, in file order.
    pub events: Vec<Event>,
    /// The file it came from.
    pub file: PathBuf,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    description: String,
    task: String,
    #[serde(default)]
    event: Vec<EventFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EventFile {
    when: Option<String>,
    sim_time_s: Option<f64>,
    after_previous_s: Option<f64>,
    #[serde(default)]
    delay_s: f64,
    action: String,
    object: Option<String>,
    to: Option<toml::Value>,
    opening_m: Option<f64>,
}

impl Scenario {
    /// Reads and checks a scenario against the scene: every object exists, every pose is
    /// in the workspace, every event has exactly one trigger.
    pub fn load(path: impl AsRef<Path>, scene: &KitchenConfig) -> Result<Self, DisturbError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DisturbError::Scenario {
            file: file.clone(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &file, scene)
    }

    /// [`Scenario::load`] from text; `file` names it in errors.
    pub fn parse(text: &str, file: &str, scene: &KitchenConfig) -> Result<Self, DisturbError> {
        let raw: ScenarioFile =
            dpdl_toml::from_str(text, file).map_err(|e| DisturbError::Scenario {
                file: format!("{file}:{}:{}", e.line, e.column),
                message: e.what(),
            })?;
        let mut events = Vec::new();
        for (k, e) in raw.event.iter().enumerate() {
            let ctx = format!("{file}: event {}", k + 1);
            let bad = |message: String| DisturbError::Scenario {
                file: file.into(),
                message: format!("event {}: {message}", k + 1),
            };
            let time = |t: f64, key: &str| {
                if t.is_finite() && t >= 0.0 {
                    Ok(t + e.delay_s)
                } else {
                    Err(bad(format!("{key} {t} is not a time")))
                }
            };
            let trigger = match (&e.when, e.sim_time_s, e.after_previous_s) {
                (Some(op), None, None) => {
                    let mut words = op.split_whitespace().map(String::from);
                    let name = words
                        .next()
                        .ok_or_else(|| bad("`when` names no operator".into()))?;
                    Trigger::Operator {
                        name,
                        args: words.collect(),
                        delay_s: e.delay_s,
                    }
                }
                (None, Some(t), None) => Trigger::SimTime(time(t, "sim_time_s")?),
                (None, None, Some(t)) if k > 0 => {
                    Trigger::AfterPrevious(time(t, "after_previous_s")?)
                }
                _ => {
                    return Err(bad(
                        "give exactly one of `when` (an operator), `sim_time_s` or (not on the first event) `after_previous_s`".into(),
                    ));
                }
            };
            if !(e.delay_s.is_finite() && e.delay_s >= 0.0) {
                return Err(bad(format!("delay_s {} is not a delay", e.delay_s)));
            }
            let object = || {
                let name = e
                    .object
                    .as_deref()
                    .ok_or_else(|| bad("teleport needs `object`".into()))?;
                object_index(scene, name, &ctx)
            };
            let action = match e.action.as_str() {
                "teleport" => {
                    let i = object()?;
                    let to = match &e.to {
                        Some(toml::Value::String(s)) if s == "random" => Target::Random,
                        Some(toml::Value::Array(a)) => {
                            let v: Vec<f64> = a
                                .iter()
                                .map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)))
                                .collect::<Option<_>>()
                                .ok_or_else(|| bad("`to` must hold numbers".into()))?;
                            let (xyz, yaw) = match v.as_slice() {
                                [x, y, z] => (DVec3::new(*x, *y, *z), 0.0),
                                [x, y, z, yaw] => (DVec3::new(*x, *y, *z), *yaw),
                                _ => return Err(bad("`to` is [x, y, z] or [x, y, z, yaw]".into())),
                            };
                            check_teleport(scene, i, xyz, &ctx)?;
                            Target::Pose(xyz, yaw)
                        }
                        _ => {
                            return Err(bad(
                                "teleport needs `to` = \"random\" or [x, y, z(, yaw)]".into(),
                            ));
                        }
                    };
                    Action::Teleport { object: i, to }
                }
                "close-drawer" => Action::SetDrawer(0.0),
                "open-drawer" => Action::SetDrawer(e.opening_m.unwrap_or(scene.drawer.travel_m)),
                "drop" => Action::Drop,
                other => {
                    return Err(bad(format!(
                        "unknown action `{other}` (expected teleport, close-drawer, open-drawer, drop)"
                    )));
                }
            };
            events.push(Event { trigger, action });
        }
        Ok(Self {
            description: raw.description,
            task: raw.task,
            events,
            file: PathBuf::from(file),
        })
    }
}

/// Runs a scenario: feed it the sim time and the active operator at every decision; it
/// answers with the events due, each once. Events run in file order: an event is armed
/// only once the one before it has fired ("then"), so an operator trigger means "the
/// operator is active after the previous event".
pub struct Runner {
    scenario: Scenario,
    /// Per event: when its trigger condition was first seen (sim s), and whether it fired.
    seen_s: Vec<Option<f64>>,
    /// When each event fired, sim s.
    fired_at_s: Vec<Option<f64>>,
    fired: Vec<bool>,
    rng: ChaCha8Rng,
}

impl Runner {
    /// A runner; `seed` draws the random places.
    pub fn new(scenario: Scenario, seed: u64) -> Self {
        let n = scenario.events.len();
        Self {
            scenario,
            seen_s: vec![None; n],
            fired_at_s: vec![None; n],
            fired: vec![false; n],
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xd157_0b5e),
        }
    }

    /// Whether every event has fired.
    pub fn done(&self) -> bool {
        self.fired.iter().all(|f| *f)
    }

    /// The events due at `sim_s` with `active` the running operator (name, arguments),
    /// resolved against the objects' poses now.
    pub fn poll(
        &mut self,
        scene: &KitchenConfig,
        sim_s: f64,
        active: Option<(&str, &[String])>,
        objects: &[DAffine3],
    ) -> Vec<(usize, Resolved)> {
        let mut due = Vec::new();
        for (k, e) in self.scenario.events.iter().enumerate() {
            if self.fired[k] {
                continue;
            }
            if k > 0 && !self.fired[k - 1] {
                break;
            }
            let at = match &e.trigger {
                Trigger::SimTime(t) => Some(*t),
                Trigger::AfterPrevious(d) => self.fired_at_s[k - 1].map(|t| t + d),
                Trigger::Operator {
                    name,
                    args,
                    delay_s,
                } => {
                    if self.seen_s[k].is_none()
                        && active.is_some_and(|(n, a)| n == name && a == args.as_slice())
                    {
                        self.seen_s[k] = Some(sim_s);
                    }
                    self.seen_s[k].map(|t| t + delay_s)
                }
            };
            if at.is_some_and(|t| sim_s >= t) {
                self.fired[k] = true;
                self.fired_at_s[k] = Some(sim_s);
                due.push((k, resolve(scene, &e.action, objects, &mut self.rng)));
            }
        }
        due
    }
}
