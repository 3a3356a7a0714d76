//! The `fusion-hub` binary: parses flags, sets up tracing, calls `fusion_hub::run` (or
//! one of the `render` and `bench` commands).

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap fusion hub: shared heatmap, statistics and cleaning plans")]
struct Args {
    /// The site directory holding site.toml and its map.
    #[arg(long, default_value = "deploy/sites/foodcourt", global = true)]
    site: PathBuf,
    /// Write heatmap_all.png, risk_all.png, heatmap_all.json and report.json here at shutdown.
    #[arg(long, global = true)]
    out: Option<PathBuf>,
    /// The clock the time windows run on.
    #[arg(long, value_enum, default_value = "wall")]
    clock: fusion_hub::ClockMode,
    /// Record what the hub consumes and makes to this MCAP file (Foxglove opens it).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Serve the live dashboard and `/metrics` over HTTP here (e.g. 127.0.0.1:8080).
    #[arg(long)]
    http: Option<std::net::SocketAddr>,
    #[command(flatten)]
    resilience: fusion_hub::ResilienceArgs,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Draws a heatmap JSON (as the queryables answer it) over the site's map as a PNG.
    Render {
        #[arg(long)]
        heatmap: PathBuf,
        #[arg(long = "png")]
        png: PathBuf,
        /// Fix the colour scale's ends (default: the map's own min to max).
        #[arg(long)]
        min: Option<f32>,
        #[arg(long)]
        max: Option<f32>,
    },
    /// Sends hostile payloads on the detection keys at a live hub (reached through the
    /// Zenoh flags before the command) and checks it refused and counted every one; with
    /// `--valid-hostile`, well-formed but hostile peers (invented ids, stamps far off,
    /// query and progress floods) beside honest cameras, and checks the hub's invariants.
    Fuzz {
        #[arg(long, default_value_t = 1_000_000)]
        count: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        valid_hostile: bool,
        /// Distinct invented camera ids (`--valid-hostile`).
        #[arg(long, default_value_t = 10_000)]
        invented_ids: u64,
        /// Honest frames per second from each site camera (`--valid-hostile`).
        #[arg(long, default_value_t = 10.0)]
        honest_hz: f64,
    },
    /// Runs the site at twice its load for a while, printing memory and latency.
    Soak {
        #[command(flatten)]
        soak: fusion_hub::soak::SoakArgs,
    },
    /// Measures splat throughput, its memory-bound ceiling and loopback latency.
    Bench {
        #[arg(long, default_value_t = 20_000)]
        observations: usize,
        #[arg(long, default_value_t = 200)]
        samples: usize,
        #[arg(long)]
        json: bool,
    },
    /// Runs a recording's inputs through the hub on its own clock, as fast as possible,
    /// and writes every window's heat and risk maps and statistics to `--out`.
    Replay { file: PathBuf },
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    node::init_tracing();
    progress_bar::enable();
    let a = Args::parse();
    match a.command {
        None => {
            let config = fusion_hub::Config {
                site_dir: a.site,
                zenoh: a.zenoh,
                out: a.out,
                clock: a.clock,
                record: a.record,
                http: a.http,
                resilience: a.resilience,
            };
            fusion_hub::run(config, node::shutdown_signal()).await
        }
        Some(Command::Render { heatmap, png, min, max }) => {
            fusion_hub::render::render_file(&a.site, &heatmap, &png, min, max)
        }
        Some(Command::Replay { file }) => {
            let out = a.out.ok_or_else(|| anyhow::anyhow!("replay needs --out DIR"))?;
            let r = fusion_hub::replay::replay(&a.site, &file, &out)?;
            println!("{}", serde_json::to_string(&r)?);
            Ok(())
        }
        Some(Command::Fuzz { count, seed, valid_hostile: true, invented_ids, honest_hz }) => {
            let site = site::Site::load(&a.site)?;
            let session = a.zenoh.open(node::Role::Node).await?;
            let args = fusion_hub::hostile::HostileArgs { count, invented_ids, honest_hz, seed };
            let r = fusion_hub::hostile::valid_hostile(&session, &site, &args).await?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            let v = r.violations();
            anyhow::ensure!(v.is_empty(), "the hub broke its invariants: {v:?}");
            Ok(())
        }
        Some(Command::Fuzz { count, seed, .. }) => {
            let site = site::Site::load(&a.site)?;
            let session = a.zenoh.open(node::Role::Node).await?;
            let r = fusion_hub::fuzz::fuzz(&session, &site, count, seed).await?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            anyhow::ensure!(r.ok(), "the hub did not refuse and count every payload, or its heat moved");
            Ok(())
        }
        Some(Command::Soak { soak }) => fusion_hub::soak::soak(&a.site, &soak).await.map(|_| ()),
        Some(Command::Bench { observations, samples, json }) => {
            let r = fusion_hub::bench::bench(&a.site, observations, samples).await?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", r.table());
            }
            Ok(())
        }
    }
}
