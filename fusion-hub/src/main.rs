//! The `fusion-hub` binary: parses flags, sets up tracing, calls `fusion_hub::run` (or
//! one of the `render` and `replay` commands). Benches, fuzzers and soak are in
//! `proxemap-tools`, not here.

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
    #[arg(long, global = true)]
    http: Option<std::net::SocketAddr>,
    /// Threads for the grid work (window sums, per-second chunks); 0: one per core. The
    /// outputs do not depend on it.
    #[arg(long, default_value_t = 0, global = true)]
    threads: usize,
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
    /// Writes a report (per-hour heat and risk pictures, occupancy and dwell plots per zone,
    /// line counts, minutes.csv, index.html) into `--out`, from the history store file
    /// `--history`, or over Zenoh (`--connect`) from whatever answers `history/*`.
    Report {
        /// Start, RFC 3339 (`2026-12-15T12:00:00Z`); the store's first minute by default.
        #[arg(long)]
        from: Option<String>,
        /// End (exclusive); the store's last minute by default.
        #[arg(long)]
        to: Option<String>,
    },
    /// Serves the dashboard alone (`--http`, 127.0.0.1:8080 by default) for the sites
    /// named (head office: every site's directory), reading each through Zenoh.
    Dashboard {
        /// Site directories, comma-separated or repeated; `--site` when none.
        #[arg(long, value_delimiter = ',')]
        sites: Vec<PathBuf>,
    },
    /// Runs a recording's inputs through the hub on its own clock, as fast as possible,
    /// and writes every window's heat and risk maps and statistics to `--out`.
    Replay { file: PathBuf },
}

fn main() -> anyhow::Result<()> {
    node::run_main(main_async())
}

async fn main_async() -> anyhow::Result<()> {
    node::init_tracing();
    progress_bar::enable();
    let a = Args::parse();
    rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .thread_name(|k| format!("grid-{k}"))
        .build_global()
        .map_err(|e| anyhow::anyhow!("starting {} grid threads: {e}", a.threads))?;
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
        Some(Command::Report { from, to }) => {
            let out = a.out.ok_or_else(|| anyhow::anyhow!("report needs --out DIR"))?;
            let history = a.resilience.history.as_deref();
            let made =
                fusion_hub::report::run(&a.site, history, &a.zenoh, from.as_deref(), to.as_deref(), &out).await?;
            println!("{}", serde_json::to_string(&made)?);
            Ok(())
        }
        Some(Command::Dashboard { sites }) => {
            let sites = if sites.is_empty() { vec![a.site] } else { sites };
            let addr = a.http.unwrap_or_else(|| std::net::SocketAddr::from(([127, 0, 0, 1], 8080)));
            fusion_hub::http::serve_alone(&sites, &a.zenoh, addr, node::shutdown_signal()).await
        }
        Some(Command::Replay { file }) => {
            let out = a.out.ok_or_else(|| anyhow::anyhow!("replay needs --out DIR"))?;
            let r = fusion_hub::replay::replay(&a.site, &file, &out)?;
            println!("{}", serde_json::to_string(&r)?);
            Ok(())
        }
    }
}
