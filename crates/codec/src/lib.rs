//! DPDL-RT codecs: the one place where library values become wire messages and back.
//!
//! - [`OperatorTable`]: the arbiter's [`Choice`] as an [`OperatorCommand`] (operator index,
//!   arguments as object indices, the table's hash) and a received command back to the
//!   ground operator it names, refusing another table's;
//! - [`predicate_state`]: a perception's probabilities for one camera frame as the
//!   [`PredicateState`] that answers it (read back with [`PredicateState::checked`]);
//! - [`WireArbiter`]: the arbiter's step between those two services.

mod arbiter;

pub use arbiter::{Answer, WireArbiter};

use dpdl_symbolic::{Choice, ChoiceKind, GroundOp, GroundTask};
use shm_types::{
    Header, ImageHeader, MAX_OPERATOR_ARGS, MAX_PREDICATES, NO_OBJECT, NO_OPERATOR,
    OperatorCommand, OperatorRefusal, OperatorStatus, PredicateState,
};

/// The predicates of the camera frame `frame` (one probability per ground fact of the table
/// `hash`, at most [`MAX_PREDICATES`]; the rest are cut), each bit set where p >= 0.5, with
/// the frame's sim time and trace, and its sequence number as `trace.frame_seq` (what the
/// message answers). `compute_us`: the backend's time on it.
pub fn predicate_state(
    hash: u64,
    probs: &[f32],
    compute_us: u32,
    frame: &ImageHeader,
) -> PredicateState {
    let n = probs.len().min(MAX_PREDICATES);
    let mut msg = PredicateState {
        domain_hash: hash,
        count: n as u32,
        compute_us,
        ..Default::default()
    };
    for (i, p) in probs[..n].iter().enumerate() {
        msg.probability[i] = *p;
        msg.set(i, *p >= 0.5);
    }
    msg.header.sim_time_ns = frame.header.sim_time_ns;
    msg.header.trace = frame.header.trace;
    msg.header.trace.frame_seq = frame.header.seq;
    msg
}

/// A ground task's operators as the wire numbers them.
#[derive(Debug, Clone)]
pub struct OperatorTable {
    hash: u64,
    ops: Vec<GroundOp>,
    /// Each operator's arguments as object indices (the domain's object table).
    args: Vec<Vec<u32>>,
}

/// A received command, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded<'a> {
    /// Its status.
    pub status: OperatorStatus,
    /// The operator to run (`Running` only).
    pub op: Option<&'a GroundOp>,
    /// Its index in the table.
    pub index: Option<usize>,
}

impl OperatorTable {
    /// The operator table of `task` (its hash is the fact and operator table's).
    pub fn new(task: &GroundTask) -> Self {
        let args = task
            .ops
            .iter()
            .map(|o| {
                o.args
                    .iter()
                    .take(MAX_OPERATOR_ARGS)
                    .map(|name| {
                        task.objects
                            .iter()
                            .position(|x| &x.name == name)
                            .map_or(NO_OBJECT, |i| i as u32)
                    })
                    .collect()
            })
            .collect();
        Self {
            hash: task.table_hash(),
            ops: task.ops.clone(),
            args,
        }
    }

    /// The table's hash, as commands carry it.
    pub fn hash(&self) -> u64 {
        self.hash
    }

    /// The number of ground operators.
    pub fn len(&self) -> usize {
        self.ops.len()
    }

    /// Whether the table has no operators.
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }

    /// Operator `i`'s arguments as a command carries them: object indices (the domain's
    /// object table), [`NO_OBJECT`] for a name that is no object.
    pub fn wire_args(&self, i: usize) -> Option<&[u32]> {
        self.args.get(i).map(Vec::as_slice)
    }

    /// `choice` as a command with `header` (the header of the predicates decided on).
    pub fn encode(&self, choice: Choice, header: Header) -> OperatorCommand {
        let (status, index) = match choice.kind {
            ChoiceKind::Idle => (OperatorStatus::Idle, None),
            ChoiceKind::Run(i) => (OperatorStatus::Running, Some(i)),
            ChoiceKind::GoalReached => (OperatorStatus::GoalReached, None),
            ChoiceKind::NoPlan => (OperatorStatus::NoPlan, None),
        };
        let mut cmd = OperatorCommand {
            header,
            domain_hash: self.hash,
            plan_epoch: choice.epoch,
            operator_index: index.map_or(NO_OPERATOR, |i| i as u32),
            status: status as u32,
            args: [NO_OBJECT; MAX_OPERATOR_ARGS],
            ..Default::default()
        };
        if let Some(args) = index.and_then(|i| self.args.get(i)) {
            cmd.args[..args.len()].copy_from_slice(args);
            cmd.arg_count = args.len() as u32;
        }
        cmd
    }

    /// What a received command asks for, or why it must be refused (another table, an
    /// unknown status, an index outside the table): any process may write commands.
    pub fn decode(&self, cmd: &OperatorCommand) -> Result<Decoded<'_>, OperatorRefusal> {
        let (status, index) = cmd.checked(self.hash, self.ops.len())?;
        Ok(Decoded {
            status,
            op: index.map(|i| &self.ops[i]),
            index,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpdl_symbolic::{Domain, Problem};

    pub(crate) fn task() -> GroundTask {
        let d = Domain::parse(
            "(define (domain t) (:requirements :strips :typing) (:types thing)
               (:predicates (held ?x - thing) (free))
               (:action grasp :parameters (?x - thing) :precondition (free)
                 :effect (and (held ?x) (not (free))))
               (:action release :parameters (?x - thing) :precondition (held ?x)
                 :effect (and (free) (not (held ?x)))))",
            "t.pddl",
        )
        .unwrap();
        let p = Problem::parse(
            "(define (problem x) (:domain t) (:objects box can - thing) (:init (free))
               (:goal (held can)))",
            "x.pddl",
            &d,
        )
        .unwrap();
        GroundTask::new(&d, &p).unwrap()
    }

    #[test]
    fn every_choice_round_trips() {
        let t = task();
        let table = OperatorTable::new(&t);
        let header = Header {
            seq: 7,
            sim_time_ns: 123,
            ..Default::default()
        };
        for (i, op) in t.ops.iter().enumerate() {
            let cmd = table.encode(
                Choice {
                    kind: ChoiceKind::Run(i),
                    epoch: 3,
                },
                header,
            );
            assert_eq!((cmd.plan_epoch, cmd.header.seq), (3, 7));
            let d = table.decode(&cmd).unwrap();
            assert_eq!(d.status, OperatorStatus::Running);
            assert_eq!(d.index, Some(i));
            assert_eq!(d.op.map(|o| &o.name), Some(&op.name));
            // The arguments name the objects by their index in the object table.
            let named: Vec<&str> = cmd.args[..cmd.arg_count as usize]
                .iter()
                .map(|&a| t.objects[a as usize].name.as_str())
                .collect();
            assert_eq!(
                named,
                op.args.iter().map(String::as_str).collect::<Vec<_>>()
            );
            assert!(
                cmd.args[cmd.arg_count as usize..]
                    .iter()
                    .all(|&a| a == NO_OBJECT)
            );
        }
        for (kind, status) in [
            (ChoiceKind::Idle, OperatorStatus::Idle),
            (ChoiceKind::GoalReached, OperatorStatus::GoalReached),
            (ChoiceKind::NoPlan, OperatorStatus::NoPlan),
        ] {
            let cmd = table.encode(Choice { kind, epoch: 0 }, header);
            assert_eq!(cmd.operator_index, NO_OPERATOR);
            let d = table.decode(&cmd).unwrap();
            assert_eq!((d.status, d.op, d.index), (status, None, None));
        }
    }

    #[test]
    fn a_predicate_frame_round_trips_and_answers_its_frame() {
        let mut frame = ImageHeader::default();
        frame.header.seq = 41;
        frame.header.sim_time_ns = 5_000;
        frame.header.trace.sim_tick = 12;
        let probs = [0.0, 0.49, 0.5, 1.0, 0.93];
        let msg = predicate_state(0xabc, &probs, 250, &frame);
        assert_eq!(msg.checked(0xabc, probs.len()).unwrap(), &probs);
        assert_eq!(
            (0..probs.len()).map(|i| msg.get(i)).collect::<Vec<_>>(),
            [false, false, true, true, true]
        );
        assert_eq!(msg.compute_us, 250);
        assert_eq!(msg.header.sim_time_ns, 5_000);
        assert_eq!(msg.header.trace.sim_tick, 12);
        assert_eq!(msg.header.trace.frame_seq, 41);
        assert!(msg.checked(0xabd, probs.len()).is_err(), "another table");
    }

    #[test]
    fn another_tables_or_a_bad_index_is_refused() {
        let table = OperatorTable::new(&task());
        let mut cmd = table.encode(
            Choice {
                kind: ChoiceKind::Run(0),
                epoch: 0,
            },
            Header::default(),
        );
        cmd.domain_hash ^= 1;
        assert!(matches!(
            table.decode(&cmd),
            Err(OperatorRefusal::OtherTable { .. })
        ));
        cmd.domain_hash ^= 1;
        cmd.operator_index = table.len() as u32;
        assert!(matches!(
            table.decode(&cmd),
            Err(OperatorRefusal::NoSuchOperator { .. })
        ));
        cmd.operator_index = 0;
        cmd.status = 99;
        assert!(matches!(
            table.decode(&cmd),
            Err(OperatorRefusal::UnknownStatus(99))
        ));
    }
}
