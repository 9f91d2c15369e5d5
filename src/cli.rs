//! Command-line definitions (clap). Values are turned into stage options in `commands/`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use qbc_curate::{ExportOptions, ScoreOptions};
use qbc_ingest::IngestOptions;
use qbc_train::{Kernels, SweepOptions, TrainOptions};

/// The defaults of the stages' options: the CLI shows them and never copies them.
fn ingest() -> IngestOptions {
    IngestOptions::default()
}
fn training() -> TrainOptions {
    TrainOptions::default()
}
fn scoring() -> ScoreOptions {
    ScoreOptions::default()
}
fn sweeping() -> SweepOptions {
    SweepOptions::default()
}

/// qbc: turn a wheelchair driver's ROS logs into a noise-robust (Tsallis q-BC) driving policy.
#[derive(Debug, Parser)]
#[command(name = "qbc", version, about, long_about = None)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The paper's experiment on the simulator: simulate drives with a few bad ones, ingest,
    /// train q = 1 and q = 0.8, score against the truth, drive both in closed loop, compare.
    Demo(DemoArgs),
    /// Show a log's topics, types, counts, rates, time range and the topics ingest would use.
    Inspect(InspectArgs),
    /// Convert ROS logs (files or folders, searched recursively) into a LeRobot v3.0 dataset.
    Ingest(IngestArgs),
    /// Show and validate a dataset: episodes, frames, fps, sources, action statistics.
    Info(InfoArgs),
    /// Train a policy with Tsallis q-BC (q = 1 is ordinary behavioral cloning).
    Train(TrainArgs),
    /// Train every q of a grid with several seeds; table and best q by held-out NLL.
    Sweep(SweepArgs),
    /// Per-frame policy mean, log-std and log-likelihood of the recorded action, as Parquet.
    Predict(PredictArgs),
    /// Score every frame's q-weight ρ with a trained policy, flag noisy segments and episodes,
    /// and write the audit report.
    Score(ScoreArgs),
    /// Write a curated dataset without what `qbc score` flagged.
    Export(ExportArgs),
    /// Show a dataset on Rerun timelines: frames, actions, the policy's output, q-weights,
    /// flags and attention maps (VisualBackProp).
    Viz(VizArgs),
    /// Simulate drives on the paper's corridor course: one ROS 2 MCAP per drive, like the real
    /// chair's, with its ground truth (`*.truth.json`) beside it.
    Sim(SimArgs),
    /// Drive a trained policy in closed loop on the simulated course from each start pattern;
    /// success, stop error, crossings, contacts, lateral RMS, jitter, attention on the sign.
    Drive(DriveArgs),
}

/// `qbc drive`.
#[derive(Debug, Args)]
pub struct DriveArgs {
    /// The run folder of the policy.
    #[arg(long)]
    pub model: PathBuf,
    /// Start patterns, comma-separated (`ccw-0` … `cw-3`), or `all`.
    #[arg(long, value_delimiter = ',', default_value = "all")]
    pub patterns: Vec<String>,
    /// Seed of the course (the shelves): the one the training logs were simulated with.
    #[arg(long, default_value_t = qbc_sim::closed_loop::DriveOptions::default().course_seed)]
    pub seed: u64,
    /// Skip the attention-on-the-sign measurement (faster).
    #[arg(long)]
    pub no_attention: bool,
    /// Decode every JPEG frame at full size (default: as the run's dataset was ingested, when
    /// it can be read; else at the DCT scale, as ingest does by default).
    #[arg(long)]
    pub full_jpeg_decode: bool,
    /// Write every trial to this .rrd file: the frames the policy saw with its attention
    /// maps, its actions, and the distances to the line and the centre line.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `qbc sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// The folder the logs go into.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Number of drives (the 8 start patterns in turn).
    #[arg(long, default_value_t = qbc_sim::record::SimOptions::default().drives)]
    pub drives: usize,
    /// Wrong operations among them, `KIND:COUNT,...` (kinds: zigzag, no-stop).
    #[arg(long, value_delimiter = ',', value_parser = parse_bad, default_values_t = default_bad())]
    pub bad: Vec<BadDrives>,
    /// Seed of the course's shelves, the bad drives' places, the noise and the light.
    #[arg(long, default_value_t = qbc_sim::record::SimOptions::default().seed)]
    pub seed: u64,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `KIND:COUNT`: how many drives of one wrong operation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BadDrives(pub qbc_schemas::truth::DriveKind, pub usize);

impl std::fmt::Display for BadDrives {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.0.name(), self.1)
    }
}

/// Parses `KIND:COUNT`.
fn parse_bad(s: &str) -> Result<BadDrives, String> {
    let (kind, n) = s
        .split_once(':')
        .ok_or_else(|| format!("{s:?}: expected KIND:COUNT, e.g. no-stop:2"))?;
    let kind: qbc_schemas::truth::DriveKind = kind.parse()?;
    if kind == qbc_schemas::truth::DriveKind::Clean {
        return Err("clean drives are the rest, not a wrong operation".into());
    }
    let n = n.parse().map_err(|e| format!("{s:?}: {e}"))?;
    Ok(BadDrives(kind, n))
}

fn default_bad() -> Vec<BadDrives> {
    qbc_sim::record::SimOptions::default()
        .bad
        .into_iter()
        .map(|(k, n)| BadDrives(k, n))
        .collect()
}

/// `qbc demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder (logs, dataset, runs, scores, demo.rrd, demo.md); an existing folder must
    /// be empty or a previous demo's.
    #[arg(long, default_value_os_t = qbc::demo::DemoOptions::default().out)]
    pub out: PathBuf,
    /// A smoke run of under a minute: 8 drives, one seed, 6 epochs, two starts driven.
    #[arg(long, conflicts_with = "paper")]
    pub quick: bool,
    /// The paper's scale: about 21 000 frames, lr 1e-5, batch 512, 100 epochs, 3 seeds.
    #[arg(long)]
    pub paper: bool,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `qbc inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Log files or rosbag2 folders.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Topic choice, as for ingest.
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// Topic overrides.
#[derive(Debug, Args, Clone)]
pub struct TopicArgs {
    /// Image topic (default: automatic, see README).
    #[arg(long)]
    pub image_topic: Option<String>,
    /// Action topic: sensor_msgs/Joy, geometry_msgs/Twist or TwistStamped (default: automatic).
    #[arg(long)]
    pub action_topic: Option<String>,
}

/// Which clock times messages.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum StampArg {
    /// The recorder's log time.
    Log,
    /// `header.stamp` of each message.
    Header,
}

impl From<qbc_ingest::Stamp> for StampArg {
    fn from(s: qbc_ingest::Stamp) -> Self {
        match s {
            qbc_ingest::Stamp::Log => StampArg::Log,
            qbc_ingest::Stamp::Header => StampArg::Header,
        }
    }
}

impl From<StampArg> for qbc_ingest::Stamp {
    fn from(s: StampArg) -> Self {
        match s {
            StampArg::Log => qbc_ingest::Stamp::Log,
            StampArg::Header => qbc_ingest::Stamp::Header,
        }
    }
}

/// `qbc ingest`.
#[derive(Debug, Args)]
pub struct IngestArgs {
    /// Log files, rosbag2 folders, or folders to search for logs.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The dataset folder (created, or extended with logs it does not hold yet).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Topic choice.
    #[command(flatten)]
    pub topics: TopicArgs,
    /// Joy axes read as forward,turn (WHILL convention: 1,0).
    #[arg(long, default_value = format_pair(ingest().action_axes), value_parser = parse_pair::<usize>)]
    pub action_axes: [usize; 2],
    /// Twist linear.x that means full forward deflection.
    #[arg(long, default_value_t = ingest().max_linear)]
    pub max_linear: f64,
    /// Twist angular.z that means full left deflection.
    #[arg(long, default_value_t = ingest().max_angular)]
    pub max_angular: f64,
    /// Clock for pairing and splitting.
    #[arg(long, value_enum, default_value_t = ingest().stamp.into())]
    pub stamp: StampArg,
    /// Subsample every log's camera to this rate (frames per second).
    #[arg(long)]
    pub fps: Option<u32>,
    /// Oldest action (seconds before the frame) that may label it.
    #[arg(long, default_value_t = ingest().max_age_s)]
    pub max_age: f64,
    /// Still thresholds |forward|,|turn| below which the chair stands still.
    #[arg(long, default_value = format_pair(ingest().still), value_parser = parse_pair::<f32>)]
    pub still: [f32; 2],
    /// Seconds of standing still that end an episode.
    #[arg(long, default_value_t = ingest().split_on_stop_s)]
    pub split_on_stop: f64,
    /// Keep every log as one episode.
    #[arg(long)]
    pub no_split: bool,
    /// Stored image size, WIDTHxHEIGHT.
    #[arg(long, default_value = format_size(ingest().size), value_parser = parse_size)]
    pub size: (u32, u32),
    /// Decode every JPEG frame at full size before the resize, not at the smallest DCT scale
    /// (1/2, 1/4, 1/8) that still covers --size (slower; on average under a level apart).
    #[arg(long)]
    pub full_jpeg_decode: bool,
    /// Data files roll over at this size in MB (LeRobot's default).
    #[arg(long, default_value_t = ingest().data_file_mb)]
    pub data_file_mb: u64,
    /// Frames waiting for an earlier one (by time) later in the file may take this many MB per
    /// log being converted; a log further out of order is refused.
    #[arg(long, default_value_t = ingest().max_reorder_mb)]
    pub max_reorder_mb: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `qbc info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// Options every training run takes (`qbc train`, `qbc sweep`).
#[derive(Debug, Args, Clone)]
pub struct TrainingArgs {
    /// Adam learning rate.
    #[arg(long, default_value_t = training().lr)]
    pub lr: f64,
    /// Frames per step.
    #[arg(long, default_value_t = training().batch_size)]
    pub batch_size: usize,
    /// Passes over the training frames.
    #[arg(long, default_value_t = training().epochs)]
    pub epochs: usize,
    /// Fraction of episodes held out for the test NLL.
    #[arg(long, default_value_t = training().test_fraction)]
    pub test_fraction: f64,
    /// Episodes held out, instead of a random fraction (comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub test_episodes: Option<Vec<u64>>,
    /// Continue from the last complete epoch (of every run, for a sweep).
    #[arg(long)]
    pub resume: bool,
    /// Refuse datasets whose decoded frames need more memory than this (GiB).
    #[arg(long, default_value_t = (training().max_memory >> 30) as f64)]
    pub max_memory_gb: f64,
    /// Kernel set of the convolutions, for debugging: auto, avx512, gemm or candle (the
    /// reference, 10-30x slower).
    #[arg(long, hide = true, default_value_t = training().policy.kernels, value_parser = parse_kernels)]
    pub kernels: Kernels,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `qbc train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// The run folder (checkpoint, config.json, metrics.csv).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Tsallis q: 1 is ordinary behavioral cloning, below 1 ignores unlikely (noisy) samples.
    #[arg(long, default_value_t = training().q)]
    pub q: f64,
    /// Seed of the split, initial weights and shuffles.
    #[arg(long, default_value_t = training().seed)]
    pub seed: u64,
    /// The training options.
    #[command(flatten)]
    pub training: TrainingArgs,
    /// Stream the learning curves to Rerun (with --save, --connect or --spawn).
    #[arg(long, requires = "sink")]
    pub rerun: bool,
    /// Where the learning curves go (with --rerun).
    #[command(flatten)]
    pub sink: SinkArgs,
}

/// `qbc sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// The sweep folder: one run folder per (q, seed), sweep.csv and sweep.md.
    #[arg(short, long)]
    pub out: PathBuf,
    /// The q values (the paper: 1.0 down to 0.1 by 0.1).
    #[arg(long, value_delimiter = ',', default_values_t = sweeping().qs)]
    pub q: Vec<f64>,
    /// Seeds per q: 0..N.
    #[arg(long, default_value_t = sweeping().seeds.len() as u64)]
    pub seeds: u64,
    /// Ground truth (`*.truth.json` files or folders of them, as `qbc score --truth` takes):
    /// each run is also scored on the clean frames of its held-out episodes.
    #[arg(long, num_args = 1..)]
    pub truth: Vec<PathBuf>,
    /// The training options of every run.
    #[command(flatten)]
    pub training: TrainingArgs,
}

/// `qbc predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// The run folder of a trained policy.
    #[arg(long)]
    pub model: PathBuf,
    /// Output Parquet file.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Frames per forward pass.
    #[arg(long, default_value_t = training().batch_size)]
    pub batch_size: usize,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `qbc score`.
#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// The run folder of a trained policy.
    #[arg(long)]
    pub model: PathBuf,
    /// Output folder: samples/segments/episodes.parquet, summary.json, report.md/html.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Tsallis q of ρ = exp((1−q)·logp) [default: the run's q].
    #[arg(long)]
    pub q: Option<f64>,
    /// Frames per forward pass.
    #[arg(long, default_value_t = scoring().batch_size)]
    pub batch_size: usize,
    /// A frame is surprising when ½·Σ((a − μ)/σ)² of its recorded action exceeds this (nats;
    /// a policy that fits the frame goes this far out with odds e^−NATS).
    #[arg(long, default_value_t = scoring().flag_surprise, value_name = "NATS")]
    pub flag_surprise: f64,
    /// Other episodes each frame's action is compared with: the K whose nearest image (24x24
    /// grey thumbnails) is nearest, one frame each; 0 compares none, at least 3 otherwise (a
    /// majority; fewer other episodes than 3 compare nothing). The search is exhaustive:
    /// its time grows with the square of the frames (about 3.7 s for 15 000 frames on 2 cores).
    #[arg(long, default_value_t = scoring().neighbours, value_name = "K")]
    pub neighbours: usize,
    /// The least spread of the neighbours' actions per dimension (action units): agreeing
    /// neighbours are trusted no further than the stick's own noise.
    #[arg(long, default_value_t = scoring().neighbour_floor, value_name = "SPREAD")]
    pub neighbour_floor: f64,
    /// A frame is also surprising when ½·Σ((a − m)/s)² of its action against its neighbours'
    /// median m and robust spread s (1.4826 × MAD) exceeds this (nats): it contradicts the
    /// other demonstrations, whatever the policy learned.
    #[arg(long, default_value_t = scoring().flag_contradiction, value_name = "NATS")]
    pub flag_contradiction: f64,
    /// The first seconds of every episode are never flagged (setting off from rest).
    #[arg(long, default_value_t = scoring().skip_start_s, value_name = "SECONDS")]
    pub skip_start: f64,
    /// Surprising frames with at most this many seconds of other frames between them form one
    /// segment.
    #[arg(long, default_value_t = scoring().merge_gap_s, value_name = "SECONDS")]
    pub merge_gap: f64,
    /// Shorter segments are not flagged (seconds).
    #[arg(long, default_value_t = scoring().min_segment_s, value_name = "SECONDS")]
    pub min_segment: f64,
    /// A trained episode whose mean logp lies more than this many robust SDs below the
    /// trained episodes' median is flagged, with or without segments.
    #[arg(long, default_value_t = scoring().flag_episode_z, value_name = "SDS")]
    pub flag_episode_z: f64,
    /// Thumbnails of the worst moments in the report.
    #[arg(long, default_value_t = scoring().thumbnails)]
    pub thumbnails: usize,
    /// Ground truth to check the flags against: `*.truth.json` files (`qbc sim` writes one
    /// beside each log) or folders of them; precision and recall go into summary.json and the
    /// report.
    #[arg(long, num_args = 1..)]
    pub truth: Vec<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// What `qbc export` leaves out.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum DropArg {
    /// The frames of flagged segments (an episode cut in the middle becomes two; an episode
    /// flagged by its mean logp alone has no segment and stays whole).
    Segments,
    /// Whole flagged episodes.
    Episodes,
    /// Nothing (use with --weights).
    Nothing,
}

impl From<qbc_curate::Drop> for DropArg {
    fn from(d: qbc_curate::Drop) -> Self {
        match d {
            qbc_curate::Drop::Segments => DropArg::Segments,
            qbc_curate::Drop::Episodes => DropArg::Episodes,
            qbc_curate::Drop::Nothing => DropArg::Nothing,
        }
    }
}

impl From<DropArg> for qbc_curate::Drop {
    fn from(d: DropArg) -> Self {
        match d {
            DropArg::Segments => qbc_curate::Drop::Segments,
            DropArg::Episodes => qbc_curate::Drop::Episodes,
            DropArg::Nothing => qbc_curate::Drop::Nothing,
        }
    }
}

/// `qbc export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The scored dataset folder.
    pub dataset: PathBuf,
    /// The output folder of `qbc score`.
    #[arg(long)]
    pub scores: PathBuf,
    /// The new dataset folder (must not exist).
    #[arg(short, long)]
    pub out: PathBuf,
    /// What to leave out.
    #[arg(long, value_enum, default_value_t = ExportOptions::default().drop.into())]
    pub drop: DropArg,
    /// Pieces of an episode left shorter than this by a cut are left out too.
    #[arg(long, default_value_t = ExportOptions::default().min_frames, value_name = "FRAMES")]
    pub min_frames: usize,
    /// Add a `weight` column (ρ / mean ρ) to every frame.
    #[arg(long)]
    pub weights: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Which attention maps `qbc viz` computes.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum AttentionArg {
    /// None.
    None,
    /// Bojarski et al.'s VisualBackProp.
    Original,
    /// The paper's modified VisualBackProp.
    Modified,
    /// All four variants of the paper's Fig. 10.
    All,
}

/// Where Rerun recordings go: a file, a running viewer, or one started for them.
#[derive(Debug, Args)]
#[group(id = "sink", multiple = false)]
pub struct SinkArgs {
    /// Write the recording to this .rrd file.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Send it to a running viewer (default URL: the viewer's own).
    #[arg(long, num_args = 0..=1, default_missing_value = rerun_url())]
    pub connect: Option<String>,
    /// Start a viewer for it (`rerun` on PATH; `pip install rerun-sdk==0.36.3`).
    #[arg(long)]
    pub spawn: bool,
}

impl SinkArgs {
    /// The sink chosen, if any.
    pub fn sink(&self) -> Option<qbc_viz::timeline::Sink> {
        use qbc_viz::timeline::Sink;
        match (&self.save, &self.connect, self.spawn) {
            (Some(path), _, _) => Some(Sink::Save(path.clone())),
            (None, Some(url), _) => Some(Sink::Connect(url.clone())),
            (None, None, true) => Some(Sink::Spawn),
            (None, None, false) => None,
        }
    }
}

/// `qbc viz`.
#[derive(Debug, Args)]
pub struct VizArgs {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// A run folder: adds the policy's output and its attention maps.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The output folder of `qbc score`: adds ρ, the weights and the flagged segments.
    #[arg(long)]
    pub scores: Option<PathBuf>,
    /// Episodes to show (comma-separated; default all).
    #[arg(long, value_delimiter = ',')]
    pub episodes: Option<Vec<u64>>,
    /// Attention maps to compute (with --model).
    #[arg(long, value_enum, default_value_t = AttentionArg::All)]
    pub attention: AttentionArg,
    /// Where the recordings go.
    #[command(flatten)]
    pub sink: SinkArgs,
    /// Frames per forward pass of the policy, and per piece of the recording written out.
    #[arg(long, default_value_t = qbc_viz::timeline::VizOptions::default().batch_size)]
    pub batch_size: usize,
    /// Print a machine-readable summary.
    #[arg(long)]
    pub json: bool,
}

/// The gRPC URL of a viewer started with its defaults.
fn rerun_url() -> String {
    qbc_viz::timeline::DEFAULT_CONNECT_URL.to_string()
}

/// Parses a kernel set by its name.
fn parse_kernels(s: &str) -> Result<Kernels, String> {
    s.parse()
}

/// `WIDTHxHEIGHT`.
fn format_size((w, h): (u32, u32)) -> String {
    format!("{w}x{h}")
}

fn format_pair<T: std::fmt::Display>([a, b]: [T; 2]) -> String {
    format!("{a},{b}")
}

/// Parses `A,B` (one argument: clap's `num_args = 2` would count `A,B` as one value).
pub fn parse_pair<T: std::str::FromStr>(s: &str) -> Result<[T; 2], String>
where
    T::Err: std::fmt::Display,
{
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected two comma-separated values, got {s:?}"))?;
    let v = |v: &str| v.trim().parse::<T>().map_err(|e| format!("{v:?}: {e}"));
    Ok([v(a)?, v(b)?])
}

/// Parses `WIDTHxHEIGHT`.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let n = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?}: {e}"));
    Ok((n(w)?, n(h)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ingest_defaults_follow_the_design() {
        let cli = Cli::try_parse_from(["qbc", "ingest", "a.mcap", "-o", "ds"]).expect("parse");
        let Command::Ingest(a) = cli.command else {
            panic!("not ingest")
        };
        assert_eq!(
            (a.action_axes, a.still, a.size),
            ([1, 0], [0.02, 0.1], (96, 96))
        );
        assert_eq!((a.max_age, a.split_on_stop, a.no_split), (0.2, 3.0, false));
    }

    /// DESIGN §4 writes the pairs `--still forward,turn` and `--action-axes 1,0`.
    #[test]
    fn pairs_are_given_comma_separated() {
        let args = [
            "qbc",
            "ingest",
            "a.mcap",
            "-o",
            "ds",
            "--still",
            "0.04,2",
            "--action-axes",
            "3, 2",
        ];
        let Command::Ingest(a) = Cli::try_parse_from(args).expect("parse").command else {
            panic!("not ingest")
        };
        assert_eq!((a.still, a.action_axes), ([0.04, 2.0], [3, 2]));
        for bad in ["0.04", "0.04,x", "1,2,3"] {
            let args = ["qbc", "ingest", "a.mcap", "-o", "ds", "--still", bad];
            assert!(Cli::try_parse_from(args).is_err(), "{bad}");
        }
    }

    /// clap's own consistency checks (unique group names, valid requirements) over every
    /// command; they otherwise only fire when a command is first parsed.
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn size_and_required_arguments() {
        assert_eq!(parse_size("160x120"), Ok((160, 120)));
        assert!(parse_size("160").is_err());
        assert!(Cli::try_parse_from(["qbc", "ingest", "a.mcap"]).is_err());
        assert!(Cli::try_parse_from(["qbc", "inspect"]).is_err());
    }
}
