//! `dpdl-train`'s command line.

use clap::{Parser, Subcommand};
use dpdl_vtcn::frame::Crop;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "DPDL-RT training: the V-TCN from recorded demonstrations",
    version
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// The high-level V-TCN: frames + joints -> the domain's predicates.
    Perception(TrainArgs),
    /// The low-level V-TCN (the paper's π_ll): frames + joints + the running operator ->
    /// the joints at the operator's end (the goal of motion's trajectory).
    Motion(TrainArgs),
    /// The paper's single V-TCN baseline: frames + joints + the task's goal -> the joints
    /// at the end of the step the demonstration was at (no operator input, no arbiter).
    Single(TrainArgs),
    /// The paper's *Pose estimation* baseline: frames + joints -> the robot base's offset,
    /// the drawer's opening, each object's centre, heading and detection
    /// (`dpdl_kitchen::pose_estimate`), from the recorded world truth (`--labels truth`).
    Pose(TrainArgs),
    /// A trained model's figures on the episodes of a data directory (e.g. scenes of
    /// evaluation seeds): a perception's per-fact accuracy, precision, recall and F1; a low
    /// level's joint error per joint and per operator and joint; a pose estimator's
    /// per-entry error.
    Evaluate {
        /// The model directory.
        #[arg(long, default_value = "models/vtcn-perception")]
        model: PathBuf,
        #[command(flatten)]
        data: DataArgs,
        /// Write the metrics as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
        /// A low level's frames whose arm has covered at most this share of its
        /// operator's move (0: before it has moved, where the image alone says where the
        /// target is; 1: every frame).
        #[arg(long, default_value_t = 1.0)]
        max_progress: f64,
    },
    /// Only build the training cache of a data directory.
    Cache {
        #[command(flatten)]
        data: DataArgs,
        /// Input size, px.
        #[arg(long, default_value_t = 96)]
        input_px: usize,
        /// The part of each image resampled, as for training (`--crop`).
        #[arg(long, value_parser = Crop::parse, default_value = "0,0,1,1")]
        crop: Crop,
        /// With the segmentation at the input's size, as training with
        /// `--fine-object-points` reads it.
        #[arg(long)]
        fine_object_points: bool,
    },
}

/// Where a frame's labels come from.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
pub enum Labels {
    /// The ground-truth predicates of the frame's tick, computed from the recorded world
    /// truth and joint state (the paper's Oracle, with today's `[predicates]`): right
    /// whichever perception ran while recording (DAgger-style data from closed-loop runs
    /// of a learned perception).
    Truth,
    /// The predicates published while recording.
    Recorded,
}

impl Labels {
    pub fn word(self) -> &'static str {
        match self {
            Labels::Truth => "truth",
            Labels::Recorded => "recorded",
        }
    }
}

/// Where the low level's target (the joints an operator ends at) comes from.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq, Debug)]
pub enum Targets {
    /// The joints the recording reached when the frame's operator ended: right for the
    /// expert's demonstrations.
    Reached,
    /// The expert's plan for the frame's operator from the recorded world truth, made at
    /// the operator's first frame and again when its target thing moved, as the expert
    /// does in closed loop, from where the expert's own plans would have left the arm:
    /// right whichever policy drove the arm (DAgger-style data from closed-loop runs of a
    /// learned policy, whose arm went elsewhere).
    Expert,
}

impl Targets {
    pub fn word(self) -> &'static str {
        match self {
            Targets::Reached => dpdl_vtcn::cache::REACHED,
            // Planned from the expert's own arm (the word of the targets planned from the
            // recorded arm, until 2026-12-22, was "expert": their caches are rebuilt).
            Targets::Expert => "expert-chained",
        }
    }
}

/// The episodes a command reads.
#[derive(clap::Args)]
pub struct DataArgs {
    /// Directory of MCAP episodes (scripts/collect's output); repeat to train on several.
    /// The episodes index.json flags as failed are left out of a directory recorded with
    /// the oracle perception and the expert (the expert stuck in one situation), and kept
    /// from one recorded with a learned perception or policy (its failures are what it
    /// must learn).
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Where the labels come from.
    #[arg(long, value_enum, default_value = "truth")]
    pub labels: Labels,
    /// Where the low level's targets come from (`motion`, `single`).
    #[arg(long, value_enum, default_value = "reached")]
    pub targets: Targets,
    /// The kitchen scene whose predicate definitions make the truth labels.
    #[arg(long, default_value = "config/kitchen.toml")]
    pub scene: PathBuf,
}

/// A training run's flags (the high and the low level share them).
#[derive(clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Where the model, its manifest, metrics, curves and checkpoints go.
    #[arg(long)]
    pub out: PathBuf,
    /// The pipeline configuration whose domain and tasks give each task's goal (`single`
    /// only: its goal input).
    #[arg(long, default_value = "config/pipeline.toml")]
    pub config: PathBuf,
    #[arg(long, default_value_t = 12)]
    pub epochs: usize,
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// CPU threads (RAYON_NUM_THREADS; default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Continue the run checkpointed in --out.
    #[arg(long)]
    pub resume: bool,
    /// A tiny network (32 px) for tests: seconds on a few episodes.
    #[arg(long)]
    pub quick: bool,
    /// Share of episodes held out for validation.
    #[arg(long, default_value_t = 0.15)]
    pub validation: f64,
    /// Input size, px (a multiple of 32).
    #[arg(long)]
    pub input_px: Option<usize>,
    /// The part of the camera image the network sees, `left,top,right,bottom` as
    /// fractions of its width and height, resampled to the input (default the whole
    /// image; with --init, a model's crop may change: same weights, other pixels).
    #[arg(long, value_parser = Crop::parse, default_value = "0,0,1,1")]
    pub crop: Crop,
    /// Channels of the frame encoder's five strided convolutions, comma-separated
    /// (default: the shipped 32,32,64,64,64; the tiny 8,8,16,16,16 with --quick).
    #[arg(long, value_delimiter = ',')]
    pub channels: Option<Vec<usize>>,
    /// Size of the Gaussian latent (default: the shipped 64; 16 with --quick).
    #[arg(long)]
    pub latent: Option<usize>,
    /// Frames in the input, 0.2 s apart (default: the paper's 3). With --init of a model
    /// of several, `--history 1` keeps its weights, the temporal kernel summed (the
    /// network answers a still scene as before and sees no motion).
    #[arg(long)]
    pub history: Option<usize>,
    /// Cap of the weight on a fact's positive frames (1: unweighted).
    #[arg(long, default_value_t = 8.0)]
    pub pos_weight_max: f64,
    /// Share of training samples whose joint input is zeroed (modality dropout), so the
    /// network learns from the image what the image shows.
    #[arg(long, default_value_t = 0.0)]
    pub joint_dropout: f64,
    /// Standard deviation of a Gaussian offset on each training sample's arm joints, rad
    /// (the start pose must not identify the scene).
    #[arg(long, default_value_t = 0.0)]
    pub joint_noise_rad: f64,
    /// `motion`, `single`: leave out the training frames where the arm has arrived, within
    /// this many rad of its operator's end (and past half its move); 0 keeps them all.
    #[arg(long, default_value_t = 0.0)]
    pub arrived_rad: f64,
    /// `motion`, `single`: weigh each sample's joint loss by its operator's share of the
    /// training samples to the power -B (0: every frame alike, 1: every operator alike).
    #[arg(long, default_value_t = 0.0)]
    pub operator_balance: f64,
    /// `motion`, `single`: train and validate on the frames whose arm has covered at most
    /// this share of its operator's move (0: before it moves; 1: every frame).
    #[arg(long, default_value_t = 1.0)]
    pub max_progress: f64,
    /// `motion`, `single` (absolute): weight, per m², of a hand loss beside the joints':
    /// the mean squared distance between where the answer and where the target put the
    /// tool centre point, through the scene's robot (0: none; the joints' term weighs 10
    /// per rad²).
    #[arg(long, default_value_t = 0.0)]
    pub hand_loss: f64,
    /// With --hand-loss: the grasp's orientation counts too, through two more points of
    /// the hand this far (m) from the tool centre point, along the approach and along the
    /// fingers' line (0: the tool centre point alone).
    #[arg(long, default_value_t = 0.0)]
    pub hand_lever_m: f64,
    /// `motion`, `single`: weight of an auxiliary pose head's MSE, the head reading the
    /// joint head's hidden layer and answering the newest frame's pose vector (the
    /// base's, the drawer's and each object's regressed entries, as `dpdl-train pose`
    /// learns them; 0: none; the joints' term weighs 10). With --init of a model without
    /// one, the head is added.
    #[arg(long, default_value_t = 0.0)]
    pub pose_aux: f64,
    /// Supervised object points beside each frame's encoding: for each segmentation class
    /// named (object1, object2: the kitchen's objects in config order; robot, drawer,
    /// handle, counter, pedestal), a spatial softmax over the first convolution's map
    /// trained to lie where that class is drawn; the encoding gets its x, y and the
    /// direction of its elongation. With --init of a model without them, they are added.
    #[arg(long, value_delimiter = ',', value_parser = dpdl_vtcn::frame::seg_class_of_name)]
    pub object_points: Vec<u8>,
    /// Weight of the object points' cross-entropy (its floor subtracted: 0 a perfect fit;
    /// the joints' term weighs 10).
    #[arg(long, default_value_t = 0.1)]
    pub object_points_weight: f64,
    /// The object points at the input's resolution (a small convolution of the input
    /// itself, trained on the segmentation at the input's size; its cache is one of its
    /// own) instead of the first convolution's half-size map.
    #[arg(long, requires = "object_points")]
    pub fine_object_points: bool,
    /// Train the object points alone: every step's loss is their cross-entropy, nothing
    /// else of the network runs or changes (a start for them before the heads read
    /// them; every epoch is kept).
    #[arg(long, requires = "object_points")]
    pub points_only: bool,
    /// `motion`, `single`: predict the target's offset from the newest frame's joints
    /// instead of the target (the answer shrinks to zero as the arm arrives).
    #[arg(long)]
    pub residual: bool,
    /// Spatial-softmax keypoints beside each frame's encoding (their x and y from a map at
    /// a quarter of the input); 0: none, the paper's network.
    #[arg(long, default_value_t = 0)]
    pub keypoints: usize,
    /// `motion`, `single` (absolute): answer the wrist modulo a half turn, as
    /// `(cos 2q7, sin 2q7)` (the fingers are symmetric). With `--init` of a model without
    /// it, its weights are kept and the wrist's output starts anew.
    #[arg(long)]
    pub wrist_symmetric: bool,
    /// `motion`, `single`: the head answers each joint with a target and a gate, the
    /// answer `(1 - s) target + s joints_now` (the hold gate; not with --residual or
    /// --wrist-symmetric). With --init of a model without it, the gates are added.
    #[arg(long)]
    pub hold_gate: bool,
    /// Fine-tune: start from this model directory's weights (same architecture and fact
    /// table) instead of random ones. Its provenance goes into the new manifest.
    #[arg(long, value_name = "MODEL_DIR")]
    pub init: Option<PathBuf>,
}
