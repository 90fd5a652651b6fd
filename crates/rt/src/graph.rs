//! `[roles.*]` of `config/pipeline.toml`: the pipeline's graph. Each role names the command
//! that plays it and the services it reads and writes; a supervisor derives from it the
//! order in which roles start, when each is ready, which ones are restarted, and what a
//! recorder records and what the live view shows.
//!
//! The start order follows from two facts of the wire contract. A stream's message is
//! lost for a reader that subscribes after it was sent (a state topic hands its last value
//! to late joiners), so a role starts only once every role reading a stream it writes is
//! ready. And one role, the *clock* (the sim), drives time: every other role answers what
//! it publishes, so it starts last, once all the others are ready, and what the others
//! write to it does not order them.

use serde::Deserialize;
use shm_types::{Delivery, service, topic};

/// The roles a pipeline has, in the order `[roles]` lists them.
pub const ROLE_NAMES: [&str; 7] = [
    "sim",
    "perception",
    "arbiter",
    "motion",
    "disturb",
    "record",
    "view",
];

/// One role of the graph.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoleSpec {
    /// The command line; placeholders in braces are filled in per run. Words are split
    /// like a shell does (quotes, no expansion).
    pub command: String,
    /// The services it may read (`shm_types::service` names, without the prefix).
    pub reads: Vec<String>,
    /// The services it writes. The role is ready once each has a publisher of its
    /// process; a role that writes nothing is ready once each service it reads has a
    /// subscriber of its process.
    pub writes: Vec<String>,
    /// Started again when it crashes mid-episode (at most 3 times an episode).
    #[serde(default)]
    pub restart: bool,
    /// Drives time: starts last, once every other role is ready. Exactly one role is.
    #[serde(default)]
    pub clock: bool,
}

impl RoleSpec {
    /// The services this role has to have opened before it counts as ready.
    pub fn readiness_services(&self) -> &[String] {
        if self.writes.is_empty() {
            &self.reads
        } else {
            &self.writes
        }
    }

    /// Whether it has a publisher on `service` once ready (false for a role that writes
    /// nothing: its readiness is its subscriptions).
    pub fn writes(&self, service: &str) -> bool {
        self.writes.iter().any(|s| s == service)
    }
}

/// `[roles]`: every role of [`ROLE_NAMES`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RolesConfig {
    /// The sim/render process.
    pub sim: RoleSpec,
    /// Perception.
    pub perception: RoleSpec,
    /// The symbolic arbiter.
    pub arbiter: RoleSpec,
    /// Motion execution.
    pub motion: RoleSpec,
    /// The disturbance tool running a scenario (started only with `--scenario`).
    pub disturb: RoleSpec,
    /// The recorder (started only with `--record FILE.mcap`).
    pub record: RoleSpec,
    /// The live view (started only with `--view`).
    pub view: RoleSpec,
}

/// A graph that cannot be used: the dotted key it is about and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GraphError {
    /// `roles.sim.writes`, or `roles` for the graph as a whole.
    pub key: String,
    /// What is wrong and what was expected.
    pub message: String,
}

impl RolesConfig {
    /// The role named `role`.
    pub fn get(&self, role: &str) -> Option<&RoleSpec> {
        Some(match role {
            "sim" => &self.sim,
            "perception" => &self.perception,
            "arbiter" => &self.arbiter,
            "motion" => &self.motion,
            "disturb" => &self.disturb,
            "record" => &self.record,
            "view" => &self.view,
            _ => return None,
        })
    }

    fn get_mut(&mut self, role: &str) -> Option<&mut RoleSpec> {
        Some(match role {
            "sim" => &mut self.sim,
            "perception" => &mut self.perception,
            "arbiter" => &mut self.arbiter,
            "motion" => &mut self.motion,
            "disturb" => &mut self.disturb,
            "record" => &mut self.record,
            "view" => &mut self.view,
            _ => return None,
        })
    }

    /// Every role with its name, in [`ROLE_NAMES`] order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, &RoleSpec)> {
        ROLE_NAMES
            .into_iter()
            .filter_map(|name| self.get(name).map(|spec| (name, spec)))
    }

    /// The canonical name of `role` (`&'static`, for a supervisor's bookkeeping), or an
    /// error naming the roles there are.
    pub fn name(&self, role: &str) -> Result<&'static str, String> {
        ROLE_NAMES
            .into_iter()
            .find(|r| *r == role)
            .ok_or_else(|| format!("no role {role:?} (roles: {})", ROLE_NAMES.join(", ")))
    }

    /// Replaces the command of `role` (a command-line override); what it reads and writes
    /// stays as declared. An unknown role is an error naming the known ones.
    pub fn set(&mut self, role: &str, command: &str) -> Result<(), String> {
        let name = self.name(role)?;
        if command.trim().is_empty() {
            return Err(format!("the command for role {name} is empty"));
        }
        if let Some(spec) = self.get_mut(name) {
            spec.command = command.to_string();
        }
        Ok(())
    }

    /// The role that drives time (checked: exactly one).
    pub fn clock(&self) -> &'static str {
        self.iter()
            .find(|(_, spec)| spec.clock)
            .map_or("sim", |(name, _)| name)
    }

    /// The role that writes `service`, if one does.
    pub fn writer_of(&self, service: &str) -> Option<&'static str> {
        self.iter()
            .find(|(_, spec)| spec.writes(service))
            .map(|(name, _)| name)
    }

    /// The roles that must be ready before `role` starts: the other non-clock roles that
    /// read a stream it writes (the clock role starts after every other role anyway).
    fn must_follow(&self, role: &str) -> Vec<&'static str> {
        let Some(spec) = self.get(role) else {
            return Vec::new();
        };
        let streams: Vec<&String> = spec
            .writes
            .iter()
            .filter(|s| topic::delivery_of(s) == Some(Delivery::Stream))
            .collect();
        self.iter()
            .filter(|(name, other)| {
                *name != role && !other.clock && other.reads.iter().any(|r| streams.contains(&r))
            })
            .map(|(name, _)| name)
            .collect()
    }

    /// The order in which to start `roles` (a subset of the graph: a run without a
    /// scenario has no disturb role): groups that start together, each once the groups
    /// before it are ready; the clock role alone in the last group.
    pub fn start_order(&self, roles: &[&'static str]) -> Vec<Vec<&'static str>> {
        let (mut groups, stuck) = self.groups(roles);
        // A cycle; `check` refuses such a graph, so this only keeps every role started.
        if !stuck.is_empty() {
            groups.push(stuck);
        }
        let clock = self.clock();
        if roles.contains(&clock) {
            groups.push(vec![clock]);
        }
        groups
    }

    /// The non-clock roles of `roles` in start groups, and those left over because they
    /// wait on each other (a cycle of streams).
    fn groups(&self, roles: &[&'static str]) -> (Vec<Vec<&'static str>>, Vec<&'static str>) {
        let clock = self.clock();
        let mut left: Vec<&'static str> = roles.iter().copied().filter(|r| *r != clock).collect();
        let mut groups: Vec<Vec<&'static str>> = Vec::new();
        while !left.is_empty() {
            let group: Vec<&'static str> = left
                .iter()
                .copied()
                .filter(|r| self.must_follow(r).iter().all(|f| !left.contains(f)))
                .collect();
            if group.is_empty() {
                break;
            }
            left.retain(|r| !group.contains(r));
            groups.push(group);
        }
        (groups, left)
    }

    /// Checks the graph: known services, one writer per service, one clock role that is
    /// not restarted, commands that are not empty, no cycle of streams between the
    /// roles that answer the clock.
    pub fn check(&self) -> Result<(), GraphError> {
        let fail = |key: String, message: String| Err(GraphError { key, message });
        let mut writer: Vec<(&str, &str)> = Vec::new();
        for (name, spec) in self.iter() {
            if spec.command.trim().is_empty() {
                return fail(
                    format!("roles.{name}.command"),
                    "expected a command line".into(),
                );
            }
            for (field, list) in [("reads", &spec.reads), ("writes", &spec.writes)] {
                for s in list {
                    if !service::ALL.contains(&s.as_str()) {
                        return fail(
                            format!("roles.{name}.{field}"),
                            format!(
                                "no service {s:?} in the wire contract (services: {})",
                                service::ALL.join(", ")
                            ),
                        );
                    }
                    if list.iter().filter(|x| *x == s).count() > 1 {
                        return fail(
                            format!("roles.{name}.{field}"),
                            format!("{s:?} is listed twice"),
                        );
                    }
                }
            }
            for s in &spec.writes {
                if let Some((other, _)) = writer.iter().find(|(_, w)| *w == s.as_str()) {
                    return fail(
                        format!("roles.{name}.writes"),
                        format!(
                            "{s:?} is written by role {other} already: a service has one writer in the graph"
                        ),
                    );
                }
                writer.push((name, s));
            }
            if spec.readiness_services().is_empty() {
                return fail(
                    format!("roles.{name}"),
                    "expected at least one service read or written (readiness is told by its ports)".into(),
                );
            }
        }
        let clocks: Vec<&str> = self
            .iter()
            .filter(|(_, s)| s.clock)
            .map(|(n, _)| n)
            .collect();
        if clocks.len() != 1 {
            return fail(
                "roles".into(),
                format!(
                    "expected exactly one role with clock = true (the one that drives time), got {}",
                    if clocks.is_empty() {
                        "none".to_string()
                    } else {
                        clocks.join(", ")
                    }
                ),
            );
        }
        let clock = clocks[0];
        if self.get(clock).is_some_and(|s| s.restart) {
            return fail(
                format!("roles.{clock}.restart"),
                "the clock role cannot be restarted: its world would start over".into(),
            );
        }
        let (_, stuck) = self.groups(&ROLE_NAMES);
        if let Some(first) = stuck.first() {
            return fail(
                format!("roles.{first}.writes"),
                format!(
                    "a cycle of streams between {}: each must start after another (a stream's reader is started before its writer)",
                    stuck.join(", ")
                ),
            );
        }
        Ok(())
    }

    /// The graph as a Markdown table (role, reads, writes, when it starts), as
    /// `dpdl-run --check` prints it and the README shows it.
    pub fn table(&self) -> String {
        let order = self.start_order(&ROLE_NAMES);
        let mut out = String::from("| role | reads | writes | starts |\n|---|---|---|---|\n");
        let list = |v: &[String]| {
            if v.is_empty() {
                "-".to_string()
            } else {
                v.iter()
                    .map(|s| format!("`{s}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        for (name, spec) in self.iter() {
            let group = order.iter().position(|g| g.contains(&name)).unwrap_or(0);
            let starts = if spec.clock {
                "last, once every other role is ready (clock)".to_string()
            } else if group == 0 {
                "first".to_string()
            } else {
                format!("after {}", order[group - 1].join(", "))
            };
            out.push_str(&format!(
                "| {name} | {} | {} | {starts}{} |\n",
                list(&spec.reads),
                list(&spec.writes),
                if spec.restart {
                    "; restarted on a crash"
                } else {
                    ""
                }
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn role(reads: &[&str], writes: &[&str]) -> RoleSpec {
        RoleSpec {
            command: "x".into(),
            reads: reads.iter().map(|s| s.to_string()).collect(),
            writes: writes.iter().map(|s| s.to_string()).collect(),
            restart: false,
            clock: false,
        }
    }

    /// The shipped graph's shape.
    fn graph() -> RolesConfig {
        let mut sim = role(
            &[service::JOINT_COMMAND, service::DISTURBANCE],
            &[
                service::CAMERA_RGB,
                service::CAMERA_SEG,
                service::JOINT_STATE,
                service::WORLD_TRUTH,
            ],
        );
        sim.clock = true;
        RolesConfig {
            sim,
            perception: role(
                &[service::CAMERA_RGB, service::JOINT_STATE],
                &[service::PREDICATES],
            ),
            arbiter: role(&[service::PREDICATES], &[service::OPERATOR]),
            motion: role(
                &[service::OPERATOR, service::JOINT_STATE],
                &[service::JOINT_COMMAND],
            ),
            disturb: role(&[service::WORLD_TRUTH], &[service::DISTURBANCE]),
            record: role(&[service::CAMERA_RGB, service::OPERATOR], &[]),
            view: role(&[service::CAMERA_RGB, service::JOINT_STATE], &[]),
        }
    }

    #[test]
    fn the_clock_starts_last_and_the_rest_together() {
        let g = graph();
        g.check().unwrap();
        assert_eq!(
            g.start_order(&["perception", "arbiter", "motion", "sim"]),
            vec![vec!["perception", "arbiter", "motion"], vec!["sim"]]
        );
        assert_eq!(g.clock(), "sim");
        assert_eq!(g.writer_of(service::OPERATOR), Some("arbiter"));
        assert_eq!(g.writer_of(service::EPISODE), None);
    }

    #[test]
    fn a_stream_reader_is_ready_before_its_writer_starts() {
        // Perception writing a stream that the arbiter reads: the arbiter goes first.
        let mut g = graph();
        g.perception.writes.push(service::EPISODE.into());
        g.arbiter.reads.push(service::EPISODE.into());
        g.check().unwrap();
        assert_eq!(
            g.start_order(&["perception", "arbiter", "motion", "sim"]),
            vec![vec!["arbiter", "motion"], vec!["perception"], vec!["sim"]]
        );
        // A state topic does not order its reader: late joiners get its last value.
        assert_eq!(
            graph().start_order(&["arbiter", "motion"]),
            vec![vec!["arbiter", "motion"]]
        );
    }

    #[test]
    fn a_cycle_of_streams_is_refused_naming_it() {
        let mut g = graph();
        g.perception.writes.push(service::EPISODE.into());
        g.arbiter.reads.push(service::EPISODE.into());
        g.arbiter.writes.push(service::CAMERA_DEPTH.into());
        g.perception.reads.push(service::CAMERA_DEPTH.into());
        let e = g.check().unwrap_err();
        assert!(e.message.contains("a cycle of streams"), "{e:?}");
    }

    #[test]
    fn bad_graphs_are_refused_with_the_key() {
        let mut g = graph();
        g.arbiter.writes.push("camera/rgbx".into());
        let e = g.check().unwrap_err();
        assert_eq!(e.key, "roles.arbiter.writes");
        assert!(e.message.contains("no service \"camera/rgbx\""), "{e:?}");

        let mut g = graph();
        g.motion.writes.push(service::OPERATOR.into());
        let e = g.check().unwrap_err();
        assert_eq!(e.key, "roles.motion.writes");
        assert!(e.message.contains("written by role arbiter"), "{e:?}");

        let mut g = graph();
        g.sim.clock = false;
        assert!(g.check().unwrap_err().message.contains("got none"));

        let mut g = graph();
        g.sim.restart = true;
        assert_eq!(g.check().unwrap_err().key, "roles.sim.restart");

        let mut g = graph();
        g.record.reads.clear();
        assert_eq!(g.check().unwrap_err().key, "roles.record");
    }

    #[test]
    fn an_override_changes_the_command_only() {
        let mut g = graph();
        g.set("arbiter", "my-arbiter --fast").unwrap();
        assert_eq!(g.arbiter.command, "my-arbiter --fast");
        assert_eq!(g.arbiter.writes, vec![service::OPERATOR.to_string()]);
        assert!(
            g.set("planner", "x")
                .unwrap_err()
                .contains("roles: sim, perception")
        );
        assert!(g.set("arbiter", " ").is_err());
    }

    #[test]
    fn a_role_without_outputs_is_ready_by_its_inputs() {
        let g = graph();
        assert_eq!(g.record.readiness_services(), g.record.reads.as_slice());
        assert_eq!(g.arbiter.readiness_services(), g.arbiter.writes.as_slice());
        assert!(g.table().contains("| sim | "));
    }
}
