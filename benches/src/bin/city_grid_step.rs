//! `World::step` (the traffic of one frame) on the city grid, for fleets of K intelligent
//! vehicles beside the ordinary ones: wall time per step (p50, p99, max), the thread's CPU
//! per step, and what the traffic did (mean speed, vehicles back from off the map, stops of
//! the overlap guard); then, for scale, one LiDAR scan of intelligent vehicle 0 (mean of 20,
//! wall). The world is stepped `--warm` frames first, untimed.
//!
//! `city_grid_step [--config config/city_grid.toml] [--k 256,1024] [--ordinary 300]
//! [--frames 1200] [--warm 100]`

use anyhow::{Context, Result, bail};
use invs_benches::thread_cpu_ms;
use invs_scenario::Config;
use invs_sim::World;
use std::path::PathBuf;
use std::time::Instant;

struct Args {
    config: PathBuf,
    ks: Vec<u32>,
    ordinary: Option<u32>,
    frames: u32,
    warm: u32,
}

fn parse() -> Result<Args> {
    let mut a = Args {
        config: PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/city_grid.toml"
        )),
        ks: vec![256, 1024],
        ordinary: None,
        frames: 1200,
        warm: 100,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--config" => a.config = PathBuf::from(value()?),
            "--k" => {
                a.ks = value()?
                    .split(',')
                    .map(|k| k.trim().parse().context("--k"))
                    .collect::<Result<_>>()?
            }
            "--ordinary" => a.ordinary = Some(value()?.parse().context("--ordinary")?),
            "--frames" => a.frames = value()?.parse().context("--frames")?,
            "--warm" => a.warm = value()?.parse().context("--warm")?,
            other => bail!("unknown argument {other}"),
        }
    }
    Ok(a)
}

fn quantile_ms(sorted_ns: &[u64], q: f64) -> f64 {
    let i = ((sorted_ns.len() - 1) as f64 * q).round() as usize;
    sorted_ns[i] as f64 / 1e6
}

fn main() -> Result<()> {
    let args = parse()?;
    let (cfg, _) = Config::load(&args.config)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| args.config.display().to_string())?;
    println!(
        "| K | vehicles | build ms | step p50 ms | p99 ms | max ms | CPU ms/step | mean speed m/s | respawns | guard stops | scan ms |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for &k in &args.ks {
        let mut c = cfg
            .with_intelligent_vehicles(k)
            .map_err(|e| anyhow::anyhow!("{}: {}", e.path, e.message))?;
        if let Some(o) = args.ordinary {
            c.traffic.ordinary_vehicles = o;
        }
        let t0 = Instant::now();
        let mut w = World::new(&c.scenario, &c.traffic, &c.lidar)?;
        let build_ms = t0.elapsed().as_secs_f64() * 1e3;
        for _ in 0..args.warm {
            w.step();
        }
        let mut ns = Vec::with_capacity(args.frames as usize);
        let (mut speed, mut speed_n) = (0.0f64, 0usize);
        let cpu0 = thread_cpu_ms();
        for _ in 0..args.frames {
            let t = Instant::now();
            w.step();
            ns.push(t.elapsed().as_nanos() as u64);
            for v in w.vehicles().iter().filter(|v| v.active) {
                speed += v.v_mps as f64;
                speed_n += 1;
            }
        }
        let cpu_ms = (thread_cpu_ms() - cpu0) / args.frames as f64;
        ns.sort_unstable();
        let mut cloud = Vec::with_capacity(w.max_points_per_scan());
        w.scan_into(0, &mut cloud);
        let t = Instant::now();
        for _ in 0..20 {
            w.scan_into(0, &mut cloud);
        }
        let scan_ms = t.elapsed().as_secs_f64() * 1e3 / 20.0;
        println!(
            "| {k} | {} | {build_ms:.0} | {:.3} | {:.3} | {:.3} | {cpu_ms:.3} | {:.2} | {} | {} | {scan_ms:.2} |",
            w.vehicles().len(),
            quantile_ms(&ns, 0.5),
            quantile_ms(&ns, 0.99),
            *ns.last().unwrap() as f64 / 1e6,
            speed / speed_n.max(1) as f64,
            w.respawns(),
            w.emergency_stops(),
        );
    }
    Ok(())
}
