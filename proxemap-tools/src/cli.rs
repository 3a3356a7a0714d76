//! The subcommands of `proxemap-tools` and what each runs.

use std::path::Path;

use anyhow::Context;

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Sends hostile payloads on the detection keys at a live hub and checks it refused and
    /// counted every one; with `--valid-hostile`, well-formed but hostile peers (invented
    /// ids, stamps far off, query and progress floods) beside honest cameras, checking the
    /// hub's invariants.
    HubFuzz {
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
    /// The hub's whole path under 1 to 1,000 sources through a real router: the offered
    /// load ramped until the hub saturates; accepted rate, latency, CPU, memory, refusals.
    LoadBench {
        #[command(flatten)]
        load: proxemap_tools::load_bench::LoadArgs,
    },
    /// A chain's head office on this machine: N sites, each with its own router and hub,
    /// bridged to a head-office router, and the head-office dashboard; how long its
    /// overview of every site's statistics takes.
    HeadOfficeBench {
        #[command(flatten)]
        ho: proxemap_tools::head_office_bench::HeadOfficeArgs,
    },
    /// Runs the site at twice its load for a while (real processes), printing memory and
    /// latency.
    HubSoak {
        #[command(flatten)]
        soak: proxemap_tools::soak::SoakArgs,
    },
    /// What a bigger floor costs the hub: the site's map tiled k x k, each size in a
    /// process of its own (peak memory, splat rate, latency, full-grid JSON and PNG query).
    /// A month of the food court's history in a real store: its size, and how fast a
    /// day's statistics and an hour's heat are read back.
    HistoryBench {
        #[arg(long, default_value_t = 30)]
        days: u32,
        /// Busy hours a day (from 10:00); the rest are an empty floor.
        #[arg(long, default_value_t = 12)]
        open_hours: u32,
        #[arg(long, default_value_t = 20)]
        reads: usize,
        /// The store file (rewritten).
        #[arg(long, default_value = "target/history-bench.redb")]
        store: std::path::PathBuf,
        #[arg(long)]
        json: bool,
    },
    FloorBench {
        /// Tiles per side, one size each (1: the site itself; 10: a hundred times its area).
        #[arg(long, value_delimiter = ',', default_value = "1,3,10")]
        tiles: Vec<u32>,
        /// Run one size in this process and print its row as JSON (what each size's
        /// process is started with).
        #[arg(long)]
        one: Option<u32>,
        #[arg(long, default_value_t = 20_000)]
        observations: usize,
        #[arg(long, default_value_t = 100)]
        samples: usize,
        #[arg(long)]
        json: bool,
    },
    /// Measures the hub's splat throughput, its memory-bound ceiling and loopback latency.
    HubBench {
        #[arg(long, default_value_t = 20_000)]
        observations: usize,
        #[arg(long, default_value_t = 200)]
        samples: usize,
        #[arg(long)]
        json: bool,
    },
    /// The whole pipeline on one simulated clock against the crowd's ground truth.
    Accuracy {
        #[arg(long, default_value_t = 5.0)]
        minutes: f64,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// `crowd`, or `walk:x0,y0;x1,y1;...[@speed]`.
        #[arg(long, default_value = "crowd")]
        scenario: String,
        /// Leave the patrol robot out (cameras only).
        #[arg(long)]
        no_robot: bool,
        #[arg(long)]
        json: bool,
    },
    /// Plays a robot's RGB-D stream (real video colour) over rmw_zenoh keys at a live
    /// `robot-agent --source ros2` and measures how late its people come (p50, p99).
    Ros2RobotBench {
        #[command(flatten)]
        args: proxemap_tools::ros2_bench::RobotBenchArgs,
    },
    /// The robot paper's Table 1 on the site: 100/150/200 m^2 sub-maps, a busy hour's heat.
    Table1 {
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        #[arg(long, default_value_t = 60.0)]
        minutes: f64,
        #[arg(long)]
        json: bool,
    },
    /// Costs the uniform, paper and proxemap plans over one heat, and the split among N
    /// cleaners.
    PlanBench {
        #[command(flatten)]
        args: PlanBenchArgs,
    },
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Base {
    /// The site's first cleaner's speed and acceleration.
    Site,
    /// The robot paper's baseline base (`DoseModel::default()`).
    Paper,
}

#[derive(Debug, clap::Args)]
pub struct PlanBenchArgs {
    /// Heatmap JSON (the hub's format); default: a synthetic food-court heat.
    #[arg(long)]
    heat: Option<std::path::PathBuf>,
    /// Seed of the synthetic heat.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    #[arg(long, default_value_t = 2)]
    cleaners: usize,
    #[arg(long, value_enum, default_value = "site")]
    base: Base,
    /// Also list every proxemap variant.
    #[arg(long)]
    variants: bool,
    #[arg(long)]
    json: bool,
}

pub async fn run(command: Command, site_dir: &Path, zenoh: node::ZenohArgs) -> anyhow::Result<()> {
    match command {
        Command::HubFuzz { count, seed, valid_hostile, invented_ids, honest_hz } => {
            let site = site::Site::load(site_dir)?;
            let session = zenoh.open(node::Role::Node).await?;
            if valid_hostile {
                let args = proxemap_tools::hostile::HostileArgs { count, invented_ids, honest_hz, seed };
                let attacker = zenoh.open(node::Role::Node).await?;
                let r = proxemap_tools::hostile::valid_hostile(&session, &attacker, &site, &args).await?;
                println!("{}", serde_json::to_string_pretty(&r)?);
                let v = r.violations();
                anyhow::ensure!(v.is_empty(), "the hub broke its invariants: {v:?}");
            } else {
                let r = proxemap_tools::fuzz::fuzz(&session, &site, count, seed).await?;
                println!("{}", serde_json::to_string_pretty(&r)?);
                anyhow::ensure!(r.ok(), "the hub did not refuse and count every payload, or its heat moved");
            }
            Ok(())
        }
        Command::Ros2RobotBench { args } => {
            let site = site::Site::load(site_dir)?;
            let session = zenoh.open(node::Role::Node).await?;
            let r = proxemap_tools::ros2_bench::run(&session, site.id(), &args).await?;
            if args.json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                println!("{}", serde_json::to_string_pretty(&r)?);
            }
            Ok(())
        }
        Command::Table1 { seeds, minutes, json } => {
            let site = site::Site::load(site_dir)?;
            let t = proxemap_tools::table1::table1(&site, &(1..=seeds).collect::<Vec<_>>(), minutes)?;
            println!("{}", if json { serde_json::to_string(&t)? } else { t.text() });
            Ok(())
        }
        Command::LoadBench { load } => {
            use proxemap_tools::load_bench;
            let r = load_bench::bench(site_dir, &load).await?;
            println!("{}", if load.json { serde_json::to_string(&r)? } else { load_bench::table(&r) });
            Ok(())
        }
        Command::HeadOfficeBench { ho } => {
            use proxemap_tools::head_office_bench;
            let r = head_office_bench::bench(site_dir, &ho).await?;
            println!("{}", if ho.json { serde_json::to_string(&r)? } else { head_office_bench::table(&r) });
            Ok(())
        }
        Command::HubSoak { soak } => proxemap_tools::soak::soak(site_dir, &soak).await.map(|_| ()),
        Command::HistoryBench { days, open_hours, reads, store, json } => {
            use proxemap_tools::history_bench;
            let r = history_bench::bench(site_dir, &store, days, open_hours, reads)?;
            println!("{}", if json { serde_json::to_string(&r)? } else { history_bench::table(&r) });
            Ok(())
        }
        Command::FloorBench { tiles, one, observations, samples, json } => {
            use proxemap_tools::floor_bench;
            if let Some(k) = one {
                let row = floor_bench::one(site_dir, k, observations, samples).await?;
                println!("{}", serde_json::to_string(&row)?);
                return Ok(());
            }
            let rows = floor_bench::all(site_dir, &tiles, observations, samples)?;
            println!("{}", if json { serde_json::to_string(&rows)? } else { floor_bench::table(&rows) });
            Ok(())
        }
        Command::HubBench { observations, samples, json } => {
            let r = proxemap_tools::hub_bench::bench(site_dir, observations, samples).await?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", r.table());
            }
            Ok(())
        }
        Command::Accuracy { minutes, seed, scenario, no_robot, json } => {
            let scenario = crowd_sim::Scenario::parse(&scenario)?;
            let f = accuracy::evaluate(site_dir, minutes, seed, scenario, !no_robot)?;
            if json {
                println!("{}", serde_json::to_string(&f)?);
            } else {
                print!("{}", accuracy_table(&f));
            }
            Ok(())
        }
        Command::PlanBench { args } => plan_bench(site_dir, &args),
    }
}

fn accuracy_table(f: &accuracy::Figures) -> String {
    let mut out = format!("{:<24} {:>10}  goal\n", "figure", "value");
    let rows = [
        ("count error median %", f.count_err_pct_median, "< 5 per window"),
        ("count error max %", f.count_err_pct_max, ""),
        ("true people (mean)", f.true_people_mean, ""),
        ("fused people (mean)", f.fused_people_mean, ""),
        ("position error median m", f.pos_err_median_m, "< 0.15"),
        ("position error p90 m", f.pos_err_p90_m, ""),
        ("double counted %", f.double_count_pct, "< 2"),
        ("missed %", f.missed_pct, ""),
        ("id switches / person-min", f.id_switches_per_person_min, ""),
        ("fused ids per person", f.fused_ids_per_person, "1 = never broken"),
        ("heat correlation", f.heat_corr, ">= 0.95"),
    ];
    for (name, v, goal) in rows {
        out.push_str(&format!("{name:<24} {v:>10.3}  {goal}\n"));
    }
    out.push_str(&format!("{:<24} {:>10.3}  < 2 over a busy hour\n", "line count error %", f.line_count_err_pct));
    out.push_str(&format!("\n{:<14} {:>14} {:>14}\n", "line", "in hub/truth", "out hub/truth"));
    for l in &f.lines {
        let (a, b) = (format!("{}/{}", l.entries, l.truth_entries), format!("{}/{}", l.exits, l.truth_exits));
        out.push_str(&format!("{:<14} {a:>14} {b:>14}\n", l.line));
    }
    out.push_str(&format!("\n{:<14} {:>14} {:>22} {:>8}\n", "zone", "visits h/t", "dwell median s h/t", "err %"));
    for z in &f.zones {
        let v = format!("{}/{}", z.visits, z.truth_visits);
        let d = format!("{:.0}/{:.0}", z.dwell_median_s, z.truth_dwell_median_s);
        out.push_str(&format!("{:<14} {v:>14} {d:>22} {:>8.1}\n", z.zone, z.dwell_median_err_pct));
    }
    out
}

fn plan_bench(site_dir: &Path, args: &PlanBenchArgs) -> anyhow::Result<()> {
    use planner::{bench, extra_starts, heat_from_json, synthetic_heat, DoseModel, Floor};
    let site = site::Site::load(site_dir).with_context(|| format!("loading {}", site_dir.display()))?;
    let (heat, label) = match &args.heat {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let heat = heat_from_json(&text, &site.grid).with_context(|| format!("in {}", path.display()))?;
            (heat, path.display().to_string())
        }
        None => (synthetic_heat(&site.grid, &site.config.sim, args.seed), format!("synthetic (seed {})", args.seed)),
    };
    let cleaning = &site.config.cleaning;
    let model = match (args.base, site.config.cleaners.first()) {
        (Base::Site, Some(c)) => DoseModel::for_cleaner(cleaning, c),
        _ => DoseModel::new(cleaning, DoseModel::default().max_speed_mps, DoseModel::default().accel_mps2),
    };
    let floor = Floor::of_site(&site);
    let configured: Vec<[f64; 2]> = site.config.cleaners.iter().map(|c| c.start).collect();
    let starts = extra_starts(&floor, &configured, args.cleaners.max(1));
    let start = *starts.first().context("no start position")?;
    let report = bench(site.id(), &label, &floor, &model, &heat, start, &starts, args.variants)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
