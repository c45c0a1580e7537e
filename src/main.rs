//! The `b3d-wgpu` command line.

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "b3d-wgpu", version, about = "Photo to clinical biomechanics on any GPU")]
struct Cli {
    /// Adapter to use: a case-insensitive part of its name (default: B3D_ADAPTER, else the best one).
    #[arg(long, global = true)]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the adapter, its limits and features (and every adapter with --all).
    Info {
        /// List all adapters wgpu can see.
        #[arg(long)]
        all: bool,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info { all } => {
            if all {
                let backends = wgpu_backends();
                for a in pollster::block_on(b3d_wgpu::engine::gpu::list_adapters(backends)) {
                    println!("- {} ({:?}, {:?}, driver {} {})", a.name, a.backend, a.device_type, a.driver, a.driver_info);
                }
            }
            let gpu = b3d_wgpu::open_gpu(cli.adapter).context("opening a GPU")?;
            println!("{}", gpu.report());
        }
    }
    Ok(())
}

fn wgpu_backends() -> b3d_wgpu::engine::wgpu::Backends {
    b3d_wgpu::engine::wgpu::Backends::from_env().unwrap_or(b3d_wgpu::engine::wgpu::Backends::PRIMARY)
}
