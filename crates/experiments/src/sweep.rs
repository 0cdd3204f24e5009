//! Monte Carlo over disturbance seeds and initial offsets, run on all cores: per-seed
//! metrics, their statistics, and the merge of shards run apart (cluster job arrays).

use crate::summary::RunTimings;
use crate::{ExperimentsError, StepContext};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tracking::metrics::{RunMetrics, quantile};
use tracking::tracking_core::LiftedModel;
use tracking::vehicle_sim::Signal;
use tracking::{ControllerKind, Scenario};

/// The most seeds a sweep or a robustness run takes (`--seeds`), over all its shards: a
/// closed-loop run takes about 0.1 s on one core, so a million seeds is already days of one
/// machine (hours of a job array), and more could not finish; the bound also keeps a shard's
/// list of seeds small.
pub const MAX_SEEDS: u64 = 1_000_000;

/// Checks a run's number of seeds, `0..seeds` over all shards, against [`MAX_SEEDS`].
///
/// # Errors
/// [`ExperimentsError::OutOfRange`] for more than [`MAX_SEEDS`].
pub fn check_seed_count(seeds: u64) -> Result<(), ExperimentsError> {
    if seeds > MAX_SEEDS {
        return Err(ExperimentsError::OutOfRange {
            name: "--seeds",
            expected: format!(
                "at most {MAX_SEEDS} over all shards (a run of more could not finish)"
            ),
            value: seeds,
        });
    }
    Ok(())
}

/// Reads a number the writer may have written as `null`: `serde_json` writes a NaN (a median
/// over no completed run, a non-finite run's IAE) as `null`, so the reader takes `null` back as
/// NaN instead of refusing the file it wrote.
pub(crate) fn nan_from_null<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}

/// One seed's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    /// The Monte Carlo seed.
    pub seed: u64,
    /// IAE of the lateral error.
    #[serde(deserialize_with = "nan_from_null")]
    pub iae: f64,
    /// ITAE of the lateral error.
    #[serde(deserialize_with = "nan_from_null")]
    pub itae: f64,
    /// Solves.
    pub solves: usize,
    /// Observer accuracy, when an observer ran against a disturbance.
    pub observer_accuracy: Option<f64>,
    /// The run's timings, their fields at this level of the JSON.
    #[serde(flatten)]
    pub timings: RunTimings,
}

/// Mean, 95th percentile and worst of one metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Statistic {
    /// Mean.
    #[serde(deserialize_with = "nan_from_null")]
    pub mean: f64,
    /// 95th percentile (5th for accuracy, where low is bad).
    #[serde(deserialize_with = "nan_from_null")]
    pub p95: f64,
    /// Worst value (largest, smallest for accuracy).
    #[serde(deserialize_with = "nan_from_null")]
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
    pub statistics: BTreeMap<String, Statistic>,
    /// What the shard ran (merged files keep the first shard's, as the whole run's).
    #[serde(default)]
    pub setup: Option<ShardSetup>,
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

fn statistics(results: &[SeedResult]) -> BTreeMap<String, Statistic> {
    let mut out = BTreeMap::new();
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
    // Compute per run: the machine's timings, in the same table as the control metrics.
    type Timing = (&'static str, fn(&SeedResult) -> f64);
    let timings: [Timing; 4] = [
        ("solve_ms_total", |r| r.timings.solve_ms_total),
        ("controller_ms_total", |r| r.timings.controller_ms_total),
        ("solve_us_p99", |r| r.timings.solve_us_p99),
        ("step_us_max", |r| r.timings.step_us_max),
    ];
    for (name, value) in timings {
        out.insert(
            name.to_owned(),
            statistic(&column(&|r| Some(value(r))), true),
        );
    }
    let accuracy = column(&|r| r.observer_accuracy);
    if !accuracy.is_empty() {
        out.insert("observer_accuracy".to_owned(), statistic(&accuracy, false));
    }
    out
}

/// The scenario of one Monte Carlo seed: every random disturbance and the measurement noise
/// reseeded, and the initial pose offset laterally and in heading.
pub fn seeded(base: &Scenario, seed: u64, offset_std: f64, heading_std: f64) -> Scenario {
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

/// One shard of a sweep's seeds, written `I/N` with `0 <= I < N`: the seeds `s` with
/// `s % N == I`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `I`.
    pub index: u64,
    /// The number of shards, `N`.
    pub count: u64,
}

impl Shard {
    /// The whole sweep as one shard.
    pub const ALL: Self = Self { index: 0, count: 1 };

    /// The shard written in `--shard` (`I/N`), the whole sweep without one.
    ///
    /// # Errors
    /// A malformed shard, after the option's name.
    pub fn from_option(text: Option<&str>) -> Result<Self, ExperimentsError> {
        text.map_or(Ok(Self::ALL), |text| {
            text.parse().step(|| "--shard".to_owned())
        })
    }

    /// How many of `0..seeds` are this shard's.
    pub fn seed_count(self, seeds: u64) -> u64 {
        if self.index < seeds {
            (seeds - self.index - 1) / self.count + 1
        } else {
            0
        }
    }

    /// This shard's seeds among `0..seeds`: `I, I + N, I + 2N, ...`, taken directly rather than
    /// found among all of `0..seeds` (a shard of many is a few seeds of a long range).
    ///
    /// # Errors
    /// [`check_seed_count`]'s, before any seed is listed.
    pub fn seeds(self, seeds: u64) -> Result<Vec<u64>, ExperimentsError> {
        check_seed_count(seeds)?;
        Ok((0..self.seed_count(seeds))
            .map(|k| self.index + k * self.count)
            .collect())
    }

    /// Whether `seed` is one of this shard's among `0..seeds`.
    pub fn holds(self, seed: u64, seeds: u64) -> bool {
        seed < seeds && seed % self.count == self.index
    }
}

impl std::str::FromStr for Shard {
    type Err = ExperimentsError;

    fn from_str(text: &str) -> Result<Self, ExperimentsError> {
        let invalid = |reason: &str| ExperimentsError::Parse {
            what: "shard",
            text: text.to_owned(),
            reason: reason.to_owned(),
        };
        let (index, count) = text
            .split_once('/')
            .ok_or_else(|| invalid("expected I/N"))?;
        let index = index.parse().map_err(|_| invalid("I is not a number"))?;
        let count = count.parse().map_err(|_| invalid("N is not a number"))?;
        if count == 0 || index >= count {
            return Err(invalid("expected 0 <= I < N"));
        }
        Ok(Self { index, count })
    }
}

/// What a shard of a sweep or of the robustness suite ran, recorded in its file so that a
/// merge joins only the shards of one run, all of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardSetup {
    /// [`model_fingerprint`] of the model the runs used.
    pub model: String,
    /// The run's seeds, `0..seeds`, over all shards.
    pub seeds: u64,
    /// This shard.
    pub shard: Shard,
    /// Every other setting the results depend on, as text (a sweep's initial spreads, a
    /// suite's controllers).
    pub settings: String,
}

/// A fingerprint of a model's encoded bytes (64-bit FNV-1a, hex): the same model gives the
/// same text on every machine, so shards run with different models are told apart.
pub fn model_fingerprint(bytes: &[u8]) -> String {
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |hash, &byte| {
        (hash ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{hash:016x}")
}

/// Checks that `setups`, one per shard file (`None`: a file that records none), are the
/// shards of one run, each once and none missing.
///
/// # Errors
/// [`ExperimentsError::ShardMismatch`] naming the first file that differs, the repeated shard
/// or the missing one.
pub fn check_shards<'a>(
    setups: impl IntoIterator<Item = (&'a Path, Option<&'a ShardSetup>)>,
) -> Result<(), ExperimentsError> {
    let mismatch = |path: &Path, reason: String| ExperimentsError::ShardMismatch {
        path: path.to_owned(),
        reason,
    };
    let mut first: Option<&ShardSetup> = None;
    let mut seen = Vec::new();
    for (path, setup) in setups {
        let Some(setup) = setup else {
            return Err(mismatch(
                path,
                "records no setup (written before shards recorded theirs): run it again".to_owned(),
            ));
        };
        let reference = *first.get_or_insert(setup);
        let same = |a: &ShardSetup| ShardSetup {
            shard: Shard::ALL,
            ..a.clone()
        };
        if same(setup) != same(reference) || setup.shard.count != reference.shard.count {
            return Err(mismatch(
                path,
                format!(
                    "ran model {}, seeds 0..{}, {} shards, {}; the first file ran model {}, \
                     seeds 0..{}, {} shards, {}",
                    setup.model,
                    setup.seeds,
                    setup.shard.count,
                    setup.settings,
                    reference.model,
                    reference.seeds,
                    reference.shard.count,
                    reference.settings
                ),
            ));
        }
        if seen.contains(&setup.shard.index) {
            return Err(mismatch(
                path,
                format!(
                    "shard {}/{} is given twice",
                    setup.shard.index, setup.shard.count
                ),
            ));
        }
        seen.push(setup.shard.index);
    }
    if let Some(reference) = first
        && let Some(missing) = (0..reference.shard.count).find(|index| !seen.contains(index))
    {
        return Err(ExperimentsError::ShardMismatch {
            path: PathBuf::from(format!("shard {missing}/{}", reference.shard.count)),
            reason: "no file given holds it".to_owned(),
        });
    }
    Ok(())
}

/// Checks that the seeds a shard's file holds for one of its series (`what`: `result`, `run
/// of mpc on line`), `found` in file order, are exactly the seeds of its shard (`setup`): each
/// once, none of another shard, none missing.
///
/// # Errors
/// [`ExperimentsError::ShardMismatch`] naming the file and the first seed that is wrong.
pub fn check_shard_seeds(
    path: &Path,
    setup: &ShardSetup,
    what: &str,
    found: impl IntoIterator<Item = u64>,
) -> Result<(), ExperimentsError> {
    let mismatch = |reason: String| ExperimentsError::ShardMismatch {
        path: path.to_owned(),
        reason,
    };
    let Shard { index, count } = setup.shard;
    let seeds = setup.seeds;
    // A file's setup is not checked by the run that wrote it when edited by hand.
    let expected = setup
        .shard
        .seeds(seeds)
        .map_err(|error| mismatch(error.to_string()))?;
    let mut seen = vec![false; expected.len()];
    for seed in found {
        if !setup.shard.holds(seed, seeds) {
            return Err(mismatch(format!(
                "holds a {what} for seed {seed}, which is not of shard {index}/{count} (its seeds \
                 are s < {seeds} with s % {count} == {index})"
            )));
        }
        // `holds` makes this the seed's place among the shard's seeds.
        let slot = &mut seen[((seed - index) / count) as usize];
        if *slot {
            return Err(mismatch(format!("holds a {what} for seed {seed} twice")));
        }
        *slot = true;
    }
    if let Some(missing) = seen.iter().position(|&seen| !seen) {
        return Err(mismatch(format!(
            "holds no {what} for seed {} of shard {index}/{count}",
            expected[missing]
        )));
    }
    Ok(())
}

/// Refuses a negative IAE in a shard's file: an integral of an absolute error is at least 0, so
/// the file was not written by a run (a NaN, a non-finite run's, is kept).
pub(crate) fn check_iae(
    path: &Path,
    seed: u64,
    what: &str,
    iae: f64,
) -> Result<(), ExperimentsError> {
    if iae < 0.0 {
        return Err(ExperimentsError::ShardMismatch {
            path: path.to_owned(),
            reason: format!(
                "the {what} for seed {seed} has IAE {iae}, and an IAE cannot be negative"
            ),
        });
    }
    Ok(())
}

/// What a sweep varies.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepConfig {
    /// The Monte Carlo seeds to run.
    pub seeds: Vec<u64>,
    /// Standard deviation of the initial lateral offset, m.
    pub offset_std: f64,
    /// Standard deviation of the initial heading offset, rad.
    pub heading_std: f64,
    /// What the run is, for its file ([`SweepFile::setup`]).
    pub setup: Option<ShardSetup>,
}

impl SweepConfig {
    /// Checks that the sweep can run `base` on `model`, before any run: non-negative, finite
    /// spreads, at least one seed, and a model that fits the scenario's loop (checked once
    /// here rather than by each seed's run, which would all fail alike).
    ///
    /// # Errors
    /// [`ExperimentsError::InvalidParameter`] for a negative or non-finite standard
    /// deviation or no seeds, [`tracking::TrackingError::ModelMismatch`] for a model that
    /// cannot run the scenario.
    pub fn check(&self, base: &Scenario, model: &dyn LiftedModel) -> Result<(), ExperimentsError> {
        for (name, value) in [
            ("offset-std", self.offset_std),
            ("heading-std", self.heading_std),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ExperimentsError::InvalidParameter {
                    name,
                    expected: "non-negative and finite",
                    value,
                });
            }
        }
        if self.seeds.is_empty() {
            return Err(ExperimentsError::InvalidParameter {
                name: "seeds",
                expected: "at least one seed (in this shard)",
                value: 0.0,
            });
        }
        Ok(tracking::compose::check_model_fits(base, model)?)
    }
}

/// Runs `kind` on `base` for every seed of `config`, in parallel.
///
/// # Errors
/// [`SweepConfig::check`]'s before any run, or the first seed's failure.
pub fn run(
    base: &Scenario,
    kind: ControllerKind,
    model: &Arc<dyn LiftedModel>,
    config: &SweepConfig,
) -> Result<SweepFile, ExperimentsError> {
    config.check(base, model.as_ref())?;
    let mut results = config
        .seeds
        .par_iter()
        .map(|&seed| -> Result<SeedResult, ExperimentsError> {
            let scenario = seeded(base, seed, config.offset_std, config.heading_std);
            let log =
                tracking::run_scenario(&scenario, kind, &scenario.controller, Arc::clone(model))
                    .step(|| format!("seed {seed}"))?;
            if let Some(event) = log.stopped_by() {
                return Err(ExperimentsError::RunStopped {
                    seed,
                    steps: log.records.len(),
                    event: event.to_owned(),
                });
            }
            let metrics = RunMetrics::from_log(&log);
            Ok(SeedResult {
                seed,
                iae: metrics.iae,
                itae: metrics.itae,
                solves: metrics.solves,
                observer_accuracy: metrics.observer_accuracy,
                timings: RunTimings::of(&metrics),
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    results.sort_by_key(|r| r.seed);
    Ok(SweepFile {
        scenario: base.name.clone(),
        controller: kind.name().to_owned(),
        statistics: statistics(&results),
        results,
        setup: config.setup.clone(),
    })
}

/// Merges the shards `parts` (each with the file it came from) into one sweep, seeds sorted
/// and counted once.
///
/// # Errors
/// [`ExperimentsError::ShardMismatch`] when the shards ran another model, seeds or settings,
/// one is given twice or missing, a file does not hold exactly its shard's seeds, each once,
/// or holds a negative IAE; [`ExperimentsError::SweepMismatch`] when the shards are of
/// different experiments; [`ExperimentsError::NothingToMerge`] without shards.
pub fn merge(parts: Vec<(PathBuf, SweepFile)>) -> Result<SweepFile, ExperimentsError> {
    check_shards(
        parts
            .iter()
            .map(|(path, part)| (path.as_path(), part.setup.as_ref())),
    )?;
    for (path, part) in &parts {
        // `check_shards` has refused a file without a setup.
        if let Some(setup) = &part.setup {
            check_shard_seeds(path, setup, "result", part.results.iter().map(|r| r.seed))?;
        }
        for result in &part.results {
            check_iae(path, result.seed, "result", result.iae)?;
        }
    }
    let mut merged: Option<SweepFile> = None;
    for (path, part) in parts {
        match &mut merged {
            None => merged = Some(part),
            Some(all) => {
                if all.scenario != part.scenario || all.controller != part.controller {
                    return Err(ExperimentsError::SweepMismatch {
                        path,
                        found: format!("{} on {}", part.controller, part.scenario),
                        expected: format!("{} on {}", all.controller, all.scenario),
                    });
                }
                all.results.extend(part.results);
            }
        }
    }
    let mut merged = merged.ok_or(ExperimentsError::NothingToMerge)?;
    // The merge is the whole run.
    if let Some(setup) = &mut merged.setup {
        setup.shard = Shard::ALL;
    }
    // Each seed is in one file once (checked above).
    merged.results.sort_by_key(|r| r.seed);
    merged.statistics = statistics(&merged.results);
    Ok(merged)
}

/// The sweep's statistics as a Markdown table under a title line.
pub fn markdown(file: &SweepFile) -> String {
    let mut out = format!(
        "{} on {}: {} seeds\n| metric | mean | p95 | worst |\n|---|---:|---:|---:|\n",
        file.controller,
        file.scenario,
        file.results.len()
    );
    for (name, s) in &file.statistics {
        let _ = writeln!(
            out,
            "| {name} | {:.4} | {:.4} | {:.4} |",
            s.mean, s.p95, s.worst
        );
    }
    out
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_merge_takes_only_every_shard_of_one_run_once() {
        let setup = |model: &str, index, count, settings: &str| ShardSetup {
            model: model.to_owned(),
            seeds: 10,
            shard: Shard { index, count },
            settings: settings.to_owned(),
        };
        let check = |setups: &[Option<ShardSetup>]| {
            let paths: Vec<PathBuf> = (0..setups.len())
                .map(|i| PathBuf::from(format!("part{i}.json")))
                .collect();
            check_shards(
                paths
                    .iter()
                    .zip(setups)
                    .map(|(path, setup)| (path.as_path(), setup.as_ref())),
            )
            .map_err(|error| error.to_string())
        };
        let a = Some(setup("m", 0, 2, "s"));
        let b = Some(setup("m", 1, 2, "s"));
        assert_eq!(check(&[b.clone(), a.clone()]), Ok(()));
        let missing = check(std::slice::from_ref(&a)).unwrap_err();
        assert!(missing.contains("shard 1/2"), "{missing}");
        let twice = check(&[a.clone(), a.clone()]).unwrap_err();
        assert!(
            twice.contains("part1.json") && twice.contains("twice"),
            "{twice}"
        );
        for other in [
            setup("n", 1, 2, "s"),
            setup("m", 1, 2, "t"),
            setup("m", 1, 3, "s"),
        ] {
            let error = check(&[a.clone(), Some(other)]).unwrap_err();
            assert!(error.contains("part1.json"), "{error}");
        }
        let unrecorded = check(&[a, None]).unwrap_err();
        assert!(unrecorded.contains("records no setup"), "{unrecorded}");
        // FNV-1a 64 of the empty input and of "a" (the published offset basis and vector).
        assert_eq!(model_fingerprint(b""), "cbf29ce484222325");
        assert_eq!(model_fingerprint(b"a"), "af63dc4c8601ec8c");
    }

    #[test]
    fn the_shard_option_defaults_to_the_whole_sweep_and_names_itself() {
        assert_eq!(Shard::from_option(None).ok(), Some(Shard::ALL));
        assert_eq!(
            Shard::from_option(Some("1/3")).ok(),
            Some(Shard { index: 1, count: 3 })
        );
        let error = Shard::from_option(Some("3/3")).expect_err("I >= N");
        assert!(
            error.to_string().starts_with("--shard: shard \"3/3\""),
            "{error}"
        );
    }

    #[test]
    fn a_seed_result_keeps_its_timing_fields_at_the_top_of_the_json() {
        let result = SeedResult {
            seed: 4,
            iae: 1.0,
            itae: 2.0,
            solves: 3,
            observer_accuracy: None,
            timings: RunTimings {
                solve_us_median: 5.0,
                step_us_max: 6.0,
                ..RunTimings::default()
            },
        };
        let json = serde_json::to_value(&result).expect("serialises");
        assert_eq!(json["solve_us_median"], 5.0);
        assert_eq!(json["step_us_max"], 6.0);
        assert!(json.get("timings").is_none(), "{json}");
        // An older file without the later timing fields still reads.
        let old: SeedResult = serde_json::from_str(
            r#"{"seed": 4, "iae": 1.0, "itae": 2.0, "solves": 3, "observer_accuracy": null, "solve_us_median": 5.0}"#,
        )
        .expect("reads");
        assert_eq!(old.timings.solve_us_median, 5.0);
        assert_eq!(old.timings.step_us_max, 0.0);
    }

    use super::*;

    #[test]
    fn shards_partition_the_seeds_and_bad_ones_are_named() {
        let shards: Vec<Shard> = ["0/3", "1/3", "2/3"]
            .iter()
            .map(|text| text.parse().expect("valid"))
            .collect();
        let mut all: Vec<u64> = shards
            .iter()
            .flat_map(|shard| shard.seeds(10).unwrap())
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(shards[1].seeds(10).unwrap(), [1, 4, 7]);
        for text in ["3/2", "1/0", "1", "a/2"] {
            let error = text.parse::<Shard>().expect_err(text).to_string();
            assert!(error.contains(text), "{error}");
        }
    }

    #[test]
    fn a_shard_of_many_lists_its_own_seeds_and_too_many_seeds_are_refused() {
        // The last shard of the most seeds: one seed, found without walking the others.
        let last = Shard {
            index: MAX_SEEDS - 1,
            count: MAX_SEEDS,
        };
        assert_eq!(last.seeds(MAX_SEEDS).unwrap(), [MAX_SEEDS - 1]);
        assert_eq!(last.seeds(MAX_SEEDS - 1).unwrap(), Vec::<u64>::new());
        // No overflow at the far end of the range.
        let huge = Shard {
            index: u64::MAX - 1,
            count: u64::MAX,
        };
        assert_eq!(huge.seed_count(u64::MAX), 1);
        assert!(huge.holds(u64::MAX - 1, u64::MAX));
        assert!(!huge.holds(0, u64::MAX));
        for seeds in [MAX_SEEDS + 1, 10_000_000_000, u64::MAX] {
            let error = Shard {
                index: 0,
                count: seeds,
            }
            .seeds(seeds)
            .unwrap_err();
            assert_eq!(
                error.to_string(),
                format!(
                    "--seeds must be at most 1000000 over all shards (a run of more could not \
                     finish), got {seeds}"
                )
            );
        }
    }

    fn result(seed: u64, iae: f64) -> SeedResult {
        SeedResult {
            seed,
            iae,
            itae: 2.0 * iae,
            solves: 301,
            observer_accuracy: None,
            timings: RunTimings::default(),
        }
    }

    /// A sweep shard's file `index/count` of `seeds` seeds holding `results`.
    fn shard_file(index: u64, count: u64, seeds: u64, results: Vec<SeedResult>) -> SweepFile {
        SweepFile {
            scenario: "line".to_owned(),
            controller: "mpc".to_owned(),
            statistics: statistics(&results),
            results,
            setup: Some(ShardSetup {
                model: "m".to_owned(),
                seeds,
                shard: Shard { index, count },
                settings: "offset-std 0.5, heading-std 0.05".to_owned(),
            }),
        }
    }

    #[test]
    fn a_merge_refuses_a_file_without_exactly_its_seeds_or_with_a_negative_iae() {
        let merge_of = |first: Vec<SeedResult>, second: Vec<SeedResult>| {
            merge(vec![
                (PathBuf::from("s0.json"), shard_file(0, 2, 4, first)),
                (PathBuf::from("s1.json"), shard_file(1, 2, 4, second)),
            ])
            .map_err(|error| error.to_string())
        };
        let good = || vec![result(0, 1.0), result(2, 1.5)];
        let merged = merge_of(good(), vec![result(3, 2.0), result(1, 0.5)]).unwrap();
        let seeds: Vec<u64> = merged.results.iter().map(|r| r.seed).collect();
        assert_eq!(seeds, [0, 1, 2, 3]);
        assert_eq!(merged.setup.map(|setup| setup.shard), Some(Shard::ALL));
        for (second, reason) in [
            (
                vec![result(1, 0.5)],
                "cannot merge: s1.json: holds no result for seed 3 of shard 1/2",
            ),
            (
                vec![result(1, 0.5), result(3, 2.0), result(5, 2.0)],
                "cannot merge: s1.json: holds a result for seed 5, which is not of shard 1/2 \
                 (its seeds are s < 4 with s % 2 == 1)",
            ),
            (
                vec![result(1, 0.5), result(2, 2.0), result(3, 2.0)],
                "cannot merge: s1.json: holds a result for seed 2, which is not of shard 1/2 \
                 (its seeds are s < 4 with s % 2 == 1)",
            ),
            (
                vec![result(1, 0.5), result(1, 0.5), result(3, 2.0)],
                "cannot merge: s1.json: holds a result for seed 1 twice",
            ),
            (
                vec![result(1, 0.5), result(3, -2.0)],
                "cannot merge: s1.json: the result for seed 3 has IAE -2, and an IAE cannot \
                 be negative",
            ),
        ] {
            assert_eq!(merge_of(good(), second).unwrap_err(), reason);
        }
        // One shard of one: it holds every seed (the reviewer's "3 results of 4" merged).
        let lone = |results| {
            merge(vec![(
                PathBuf::from("all.json"),
                shard_file(0, 1, 4, results),
            )])
        };
        let error = lone(vec![result(0, 1.0), result(1, 1.0), result(2, 1.0)]).unwrap_err();
        assert_eq!(
            error.to_string(),
            "cannot merge: all.json: holds no result for seed 3 of shard 0/1"
        );
    }

    #[test]
    fn a_sweep_file_holding_a_nan_reads_back_as_written() {
        let file = shard_file(0, 1, 2, vec![result(0, f64::NAN), result(1, 1.0)]);
        let text = serde_json::to_string(&file).unwrap();
        // serde_json writes a NaN as null; the reader takes it back.
        assert!(text.contains("\"iae\":null"), "{text}");
        let read: SweepFile = serde_json::from_str(&text).expect("reads what it wrote");
        assert!(read.results[0].iae.is_nan() && read.results[0].itae.is_nan());
        assert_eq!(read.results[1], file.results[1]);
        // A NaN is not negative: a non-finite run's shard still merges.
        let merged = merge(vec![(PathBuf::from("s.json"), read)]).unwrap();
        assert_eq!(merged.results.len(), 2);
    }

    #[test]
    fn statistics_of_known_values() {
        let values = [1.0, 2.0, 3.0, 4.0];
        let high = statistic(&values, true);
        assert_eq!((high.mean, high.worst), (2.5, 4.0));
        let low = statistic(&values, false);
        assert_eq!(low.worst, 1.0);
        assert!(low.p95 <= high.p95);
    }
}
