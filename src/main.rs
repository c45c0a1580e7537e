//! The `b3d-wgpu` command line.

use clap::{Parser, Subcommand};

mod cli;

#[derive(Parser)]
#[command(name = "b3d-wgpu", version, about = "Photo to clinical biomechanics on any GPU")]
struct Cli {
    /// Adapter to use: a case-insensitive part of its name, or `#K` for the K-th one `info --all`
    /// lists (default: B3D_ADAPTER, else the best one).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the adapter, its limits and features (and every adapter with --all).
    Info(cli::info::Args),
    /// Score predicted joint angles (and joint centres) against references, as in the paper.
    Eval(cli::eval::Args),
    /// Fit B3D-99 to marker trajectories (.trc/.c3d/.csv/.json): joint angles, scales, offsets.
    Fit(cli::fit::Args),
    /// Forward kinematics of an MJCF model (default B3D-99) for a batch of poses.
    Fk(cli::fk::Args),
    /// Run a DINOv3 ViT backbone on an image or pixel_values and write its tokens.
    Backbone(cli::backbone::Args),
    /// Photos to B3D-99 joint angles, scales and markers per person (SAM-3D-Body, head, IK).
    Infer(cli::infer::Args),
    /// SAM-3D-Body "body" estimate (MHR parameters, keypoints, mesh) of the persons in a photo.
    Mhr(cli::mhr::Args),
    /// The cohort after its shards: every input's status, missing and failed ones, the tables.
    Merge(cli::merge::Args),
    /// Biomechanical head: pose tokens + MHR pose -> B3D-99 qpos, scales, offsets (or `head init`).
    Head(cli::head::Args),
    /// Train the biomechanical head on cached shards by label-free distillation (inline LM).
    Train(cli::train::Args),
    /// Photos -> training shards: SAM-3D-Body once per crop and jitter variant (docs/train_data.md).
    Cache(cli::cache::Args),
    /// EM refinement of the marker map's template offsets and weights from shards (docs/em.md).
    Em(cli::em::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Info(a) => cli::info::run(a, cli.adapter.clone()),
        Command::Eval(a) => cli::eval::run(a),
        Command::Fit(a) => cli::fit::run(a, cli.adapter.clone()),
        Command::Fk(a) => cli::fk::run(a, cli.adapter.clone()),
        Command::Backbone(a) => cli::backbone::run(a, cli.adapter.clone()),
        Command::Mhr(a) => cli::mhr::run(a, cli.adapter.clone()),
        Command::Head(a) => cli::head::run(a, cli.adapter.clone()),
        Command::Infer(a) => cli::infer::run(a, cli.adapter.clone()),
        Command::Merge(a) => cli::merge::run(a),
        Command::Train(a) => cli::train::run(a, cli.adapter.clone()),
        Command::Cache(a) => cli::cache::run(a, cli.adapter.clone()),
        Command::Em(a) => cli::em::run(a, cli.adapter.clone()),
    }
}
