//! `b3d-wgpu info`: the adapter, its limits and features.

use anyhow::Context;

/// Arguments of `info`.
#[derive(clap::Args)]
pub struct Args {
    /// List all adapters wgpu can see.
    #[arg(long)]
    all: bool,
}

/// Print the chosen adapter's report (and every adapter with `--all`).
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    if args.all {
        let backends =
            b3d_wgpu::engine::wgpu::Backends::from_env().unwrap_or(b3d_wgpu::engine::wgpu::Backends::PRIMARY);
        for (k, a) in pollster::block_on(b3d_wgpu::engine::gpu::list_adapters(backends)).iter().enumerate() {
            println!("#{k} {} ({:?}, {:?}, driver {} {})", a.name, a.backend, a.device_type, a.driver, a.driver_info);
        }
    }
    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
    println!("{}", gpu.report());
    Ok(())
}
