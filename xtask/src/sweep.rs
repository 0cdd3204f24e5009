//! `cargo xtask sweep`: Monte Carlo over disturbance seeds and initial offsets on all cores,
//! with shards for cluster job arrays and a merge step.

use anyhow::{Context, Result};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;
use tracking::metrics::{RunMetrics, quantile};
use tracking::vehicle_sim::Signal;
use tracking::{ControllerKind, Scenario, output};
use tracking_core::LiftedModel;

/// Arguments of `cargo xtask sweep`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML).
    #[arg(long, required_unless_present = "merge")]
    scenario: Option<PathBuf>,
    /// Controller: mpc, apet-mpc, rbf-mpc or rbf-apet-mpc.
    #[arg(long, required_unless_present = "merge")]
    controller: Option<String>,
    /// Koopman model file (.bin); default: the committed control model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Number of Monte Carlo seeds (0..seeds).
    #[arg(long, default_value_t = 100)]
    seeds: u64,
    /// This shard of the seeds, `I/N` with 0 <= I < N: seeds s with s % N == I.
    #[arg(long)]
    shard: Option<String>,
    /// Standard deviation of the initial lateral offset, m.
    #[arg(long, default_value_t = 0.5)]
    offset_std: f64,
    /// Standard deviation of the initial heading offset, rad.
    #[arg(long, default_value_t = 0.05)]
    heading_std: f64,
    /// Merge these shard files (JSON written by earlier sweeps) instead of running.
    #[arg(long, num_args = 1..)]
    merge: Vec<PathBuf>,
    /// Output JSON file (per-seed metrics and the statistics).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
}

/// One seed's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    /// The Monte Carlo seed.
    pub seed: u64,
    /// IAE of the lateral error.
    pub iae: f64,
    /// ITAE of the lateral error.
    pub itae: f64,
    /// Solves.
    pub solves: usize,
    /// Observer accuracy, when an observer ran against a disturbance.
    pub observer_accuracy: Option<f64>,
    /// Median solve time, us.
    pub solve_us_median: f64,
}

/// Mean, 95th percentile and worst of one metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Statistic {
    /// Mean.
    pub mean: f64,
    /// 95th percentile (5th for accuracy, where low is bad).
    pub p95: f64,
    /// Worst value (largest, smallest for accuracy).
    pub worst: f64,
}

/// A sweep's JSON file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepFile {
    /// Scenario name.
    pub scenario: String,
    /// Controller name.
    pub controller: String,
    /// Per-seed results, sorted by seed.
    pub results: Vec<SeedResult>,
    /// Statistics by metric name.
    pub statistics: std::collections::BTreeMap<String, Statistic>,
}

fn statistic(values: &[f64], high_is_bad: bool) -> Statistic {
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    if high_is_bad {
        Statistic {
            mean,
            p95: quantile(values, 0.95),
            worst: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    } else {
        Statistic {
            mean,
            p95: quantile(values, 0.05),
            worst: values.iter().copied().fold(f64::INFINITY, f64::min),
        }
    }
}

fn statistics(results: &[SeedResult]) -> std::collections::BTreeMap<String, Statistic> {
    let mut out = std::collections::BTreeMap::new();
    let column = |f: &dyn Fn(&SeedResult) -> Option<f64>| -> Vec<f64> {
        results.iter().filter_map(f).collect()
    };
    out.insert("iae".to_owned(), statistic(&column(&|r| Some(r.iae)), true));
    out.insert(
        "itae".to_owned(),
        statistic(&column(&|r| Some(r.itae)), true),
    );
    out.insert(
        "solves".to_owned(),
        statistic(&column(&|r| Some(r.solves as f64)), true),
    );
    let accuracy = column(&|r| r.observer_accuracy);
    if !accuracy.is_empty() {
        out.insert("observer_accuracy".to_owned(), statistic(&accuracy, false));
    }
    out
}

/// The scenario of one Monte Carlo seed: every random disturbance and the measurement noise
/// reseeded, and the initial pose offset laterally and in heading.
fn seeded(base: &Scenario, seed: u64, offset_std: f64, heading_std: f64) -> Scenario {
    let mut scenario = base.clone();
    for (index, term) in scenario.plant.disturbance.terms.iter_mut().enumerate() {
        if let Signal::BandLimited {
            seed: term_seed, ..
        } = &mut term.signal
        {
            *term_seed = term_seed.wrapping_add(seed.wrapping_mul(1_000_003) + index as u64);
        }
    }
    scenario.plant.noise.seed = scenario.plant.noise.seed.wrapping_add(seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Box-Muller from two uniforms: a standard normal without another dependency.
    let mut normal = || {
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let [x, y, yaw] = scenario.run.initial_pose;
    let (lateral, heading) = (offset_std * normal(), heading_std * normal());
    scenario.run.initial_pose = [
        x - lateral * yaw.sin(),
        y + lateral * yaw.cos(),
        yaw + heading,
    ];
    scenario
}

fn shard(text: Option<&str>) -> Result<(u64, u64)> {
    let Some(text) = text else {
        return Ok((0, 1));
    };
    let (index, count) = text
        .split_once('/')
        .with_context(|| format!("--shard must be I/N, got {text:?}"))?;
    let index: u64 = index
        .parse()
        .with_context(|| format!("--shard index {index:?}"))?;
    let count: u64 = count
        .parse()
        .with_context(|| format!("--shard count {count:?}"))?;
    if count == 0 || index >= count {
        anyhow::bail!("--shard must satisfy 0 <= I < N, got {text}");
    }
    Ok((index, count))
}

fn print(file: &SweepFile) {
    println!(
        "{} on {}: {} seeds",
        file.controller,
        file.scenario,
        file.results.len()
    );
    println!("| metric | mean | p95 | worst |\n|---|---:|---:|---:|");
    for (name, s) in &file.statistics {
        println!("| {name} | {:.4} | {:.4} | {:.4} |", s.mean, s.p95, s.worst);
    }
}

fn write(file: &SweepFile, out: Option<&PathBuf>, force: bool) -> Result<()> {
    print(file);
    if let Some(path) = out {
        output::write_json(path, file, force)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn merge(paths: &[PathBuf], out: Option<&PathBuf>, force: bool) -> Result<()> {
    let mut merged: Option<SweepFile> = None;
    for path in paths {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let part: SweepFile = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a sweep file", path.display()))?;
        match &mut merged {
            None => merged = Some(part),
            Some(all) => {
                if all.scenario != part.scenario || all.controller != part.controller {
                    anyhow::bail!(
                        "{} is {} on {}, the others {} on {}",
                        path.display(),
                        part.controller,
                        part.scenario,
                        all.controller,
                        all.scenario
                    );
                }
                all.results.extend(part.results);
            }
        }
    }
    let mut merged = merged.context("--merge needs at least one file")?;
    merged.results.sort_by_key(|r| r.seed);
    merged.results.dedup_by_key(|r| r.seed);
    merged.statistics = statistics(&merged.results);
    write(&merged, out, force)
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
    if !args.merge.is_empty() {
        return merge(&args.merge, args.out.as_ref(), args.force);
    }
    if let Some(path) = args
        .out
        .as_ref()
        .filter(|path| path.exists() && !args.force)
    {
        anyhow::bail!("{} exists; pass --force to overwrite it", path.display());
    }
    let scenario_path = args.scenario.context("--scenario is required")?;
    let base = Scenario::from_file(&scenario_path)?;
    let kind = ControllerKind::by_name(args.controller.as_deref().unwrap_or_default())?;
    let model_path = args.model.unwrap_or_else(crate::track::default_model);
    let model: Arc<dyn LiftedModel> = Arc::new(crate::train::load_model(&model_path)?);
    let (index, count) = shard(args.shard.as_deref())?;
    for (name, value) in [
        ("offset-std", args.offset_std),
        ("heading-std", args.heading_std),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            anyhow::bail!("--{name} must be non-negative, got {value}");
        }
    }
    let seeds: Vec<u64> = (0..args.seeds).filter(|s| s % count == index).collect();
    let mut results = seeds
        .par_iter()
        .map(|&seed| -> Result<SeedResult> {
            let scenario = seeded(&base, seed, args.offset_std, args.heading_std);
            let log =
                tracking::run_scenario(&scenario, kind, &scenario.controller, Arc::clone(&model))
                    .with_context(|| format!("seed {seed}"))?;
            let metrics = RunMetrics::from_log(&log);
            Ok(SeedResult {
                seed,
                iae: metrics.iae,
                itae: metrics.itae,
                solves: metrics.solves,
                observer_accuracy: metrics.observer_accuracy,
                solve_us_median: metrics.solve_us_median,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    results.sort_by_key(|r| r.seed);
    let file = SweepFile {
        scenario: base.name.clone(),
        controller: kind.name().to_owned(),
        statistics: statistics(&results),
        results,
    };
    write(&file, args.out.as_ref(), args.force)
}
