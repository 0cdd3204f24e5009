//! Resampling of time-stamped poses and commands onto a uniform grid, split into runs at gaps.
//!
//! - The pose `(x, y, yaw)` is interpolated linearly between the two samples around a grid
//!   time, yaw unwrapped first so that it never jumps by 2 pi.
//! - The command is zero-order held: the value in force at a time is the latest command
//!   stamped at or before it. The input of step `k` (held from `t_k` to `t_k + dt`, as in a
//!   [`tracking_core::Run`]) is the command in force at the middle of the step, `t_k + dt/2`,
//!   so that a command stamped a few milliseconds after a grid time, as jitter makes it, still
//!   counts for the step it was meant for.
//! - A gap is two consecutive samples of one stream further apart than `max_gap_steps * dt`.
//!   Poses are never interpolated across a gap, and a command is not held across one; the last
//!   command before a gap (or the end) stays in force for one median command period, its
//!   nominal lifetime. Each stretch of grid times with a valid pose and command is a run.
//! - The grid is bounded before it is allocated: `dt` must be coarse enough for the stamps to
//!   carry ([`ResampleConfig::MIN_STEP_IN_RESOLUTIONS`]) and give at most
//!   [`ResampleConfig::MAX_RUN_STEPS`] steps per stretch of poses and
//!   [`ResampleConfig::MAX_TOTAL_STEPS`] in all.

use crate::error::{RecordingError, positive_finite};
use tracking_core::{Dataset, Run, unwrap_angle};

/// A pose sample: stamp (s) and `(x, y, yaw)` (m, m, rad; yaw may be wrapped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedPose {
    /// Stamp, s.
    pub t: f64,
    /// Position x, m.
    pub x: f64,
    /// Position y, m.
    pub y: f64,
    /// Heading, rad.
    pub yaw: f64,
}

/// A command sample: stamp (s), speed (m/s) and front steering angle (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedCommand {
    /// Stamp, s.
    pub t: f64,
    /// Speed, m/s.
    pub v: f64,
    /// Steering angle, rad.
    pub delta: f64,
}

/// The grid and the gap rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResampleConfig {
    /// Grid step, s.
    pub dt: f64,
    /// A gap longer than this many grid steps splits the recording (at least 1).
    pub max_gap_steps: usize,
}

impl Default for ResampleConfig {
    /// 0.1 s (the control rate of the workspace's presets), gaps over 5 steps split.
    fn default() -> Self {
        Self {
            dt: 0.1,
            max_gap_steps: 5,
        }
    }
}

impl ResampleConfig {
    /// Most grid steps one stretch of poses without a gap may span, 1,000,000: the cap the
    /// scenario loader puts on a run (`tracking::scenario::MAX_RUN_STEPS`, 28 hours at
    /// 0.1 s). Every step of a stretch is allocated before it is cut into runs, so a `dt`
    /// that gives more is refused instead of exhausting memory.
    pub const MAX_RUN_STEPS: usize = 1_000_000;

    /// Most grid steps of all stretches together, 10,000,000: ten runs of
    /// [`ResampleConfig::MAX_RUN_STEPS`]. A data set takes some 100 bytes a step (a pose and
    /// a command, each its own vector), so this keeps an import near 1 GB.
    pub const MAX_TOTAL_STEPS: usize = 10_000_000;

    /// The least `dt` in units of the grid's time resolution, 100: grid times
    /// `start + k dt` are rounded to the spacing of `f64` at the recording's largest stamp
    /// (at most `|t| f64::EPSILON`, 0.4 us at a 2025 ROS stamp), and compared with a
    /// tolerance of 1 ns; with a step of at least a hundred times the larger of the two,
    /// neither moves a grid time by more than 1 % of a step.
    pub const MIN_STEP_IN_RESOLUTIONS: f64 = 100.0;

    /// Checks `dt > 0` finite and `max_gap_steps >= 1`.
    ///
    /// # Errors
    /// [`RecordingError::InvalidSetting`].
    pub fn validate(&self) -> Result<(), RecordingError> {
        positive_finite("dt", self.dt)?;
        if self.max_gap_steps == 0 {
            return Err(RecordingError::InvalidSetting {
                name: "max_gap_steps",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        Ok(())
    }

    /// The longest spacing of two samples that is not a gap, s.
    pub fn gap_limit(&self) -> f64 {
        self.max_gap_steps as f64 * self.dt
    }

    /// Checks that the stamps, whose largest magnitude is `largest_stamp` (s), can carry the
    /// grid: `dt` at least [`ResampleConfig::MIN_STEP_IN_RESOLUTIONS`] times the grid's time
    /// resolution (the larger of the `f64` spacing at `largest_stamp` and the tolerance of
    /// time comparisons).
    ///
    /// # Errors
    /// [`RecordingError::InvalidSetting`] naming `dt`.
    pub fn check_stamp_resolution(&self, largest_stamp: f64) -> Result<(), RecordingError> {
        let resolution = (largest_stamp.abs() * f64::EPSILON).max(time_tolerance(self.dt));
        if self.dt >= Self::MIN_STEP_IN_RESOLUTIONS * resolution {
            Ok(())
        } else {
            Err(RecordingError::InvalidSetting {
                name: "dt",
                value: self.dt,
                reason: "is finer than the stamps can carry: a step must be at least 100 \
                         times the larger of the f64 spacing at the largest stamp \
                         (|t| * 2.2e-16 s, so 40 us at a 2025 ROS stamp) and the 1 ns time \
                         tolerance, or grid times are off by over 1 % of a step",
            })
        }
    }
}

/// Tolerance on time comparisons, s: a stamp and a grid time computed as `start + k dt` agree
/// to rounding, so a sample exactly on the grid is not lost to it.
fn time_tolerance(dt: f64) -> f64 {
    1e-9 * dt.max(1.0)
}

/// A gap in one stream: the stamps of the samples on either side, s.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// `pose` or `command`.
    pub stream: &'static str,
    /// Stamp of the last sample before the gap, s.
    pub start: f64,
    /// Stamp of the first sample after it, s.
    pub end: f64,
}

/// One output run: its first grid time (s, on the recording's clock) and its sample count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSpan {
    /// Grid time of the first sample, s.
    pub start: f64,
    /// Number of pose samples (one more than inputs).
    pub samples: usize,
}

/// Statistics of one stream after validation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamStats {
    /// Samples given.
    pub samples: usize,
    /// Samples with the same stamp as the one before, dropped.
    pub duplicates: usize,
    /// First stamp, s.
    pub first: f64,
    /// Last stamp, s.
    pub last: f64,
    /// Median spacing of consecutive stamps, s (0 with fewer than 2 samples).
    pub median_period: f64,
    /// Largest spacing, s.
    pub max_period: f64,
}

impl StreamStats {
    /// Mean rate `(samples - 1) / (last - first)`, Hz (0 when undefined).
    pub fn rate_hz(&self) -> f64 {
        let kept = self.samples - self.duplicates;
        if kept < 2 || self.last <= self.first {
            0.0
        } else {
            (kept - 1) as f64 / (self.last - self.first)
        }
    }
}

/// What the resampling did, beside the data set.
#[derive(Debug, Clone, PartialEq)]
pub struct ResampleSummary {
    /// The grid and gap rule used.
    pub config: ResampleConfig,
    /// Pose stream statistics.
    pub pose: StreamStats,
    /// Command stream statistics.
    pub command: StreamStats,
    /// Every gap of either stream, in time order per stream.
    pub gaps: Vec<Gap>,
    /// The runs kept.
    pub runs: Vec<RunSpan>,
    /// Pose samples that fall in no run (before the first, in gaps, in a stretch shorter than
    /// two grid samples), plus duplicates.
    pub dropped_poses: usize,
    /// Command samples that fall in no run and are in force at no step, plus duplicates.
    pub dropped_commands: usize,
}

/// A stamp and its values.
type Sample<const N: usize> = (f64, [f64; N]);

/// Checks finiteness and order, and drops samples whose stamp equals the previous one.
fn validate_stream<const N: usize>(
    stream: &str,
    samples: &[Sample<N>],
    fields: [&'static str; N],
) -> Result<(Vec<Sample<N>>, StreamStats), RecordingError> {
    let mut kept: Vec<Sample<N>> = Vec::with_capacity(samples.len());
    let mut duplicates = 0;
    for (index, (t, values)) in samples.iter().enumerate() {
        if !t.is_finite() {
            return Err(RecordingError::NonFinite {
                stream: stream.to_owned(),
                index,
                field: "t",
                value: *t,
            });
        }
        for (field, value) in fields.iter().zip(values) {
            if !value.is_finite() {
                return Err(RecordingError::NonFinite {
                    stream: stream.to_owned(),
                    index,
                    field,
                    value: *value,
                });
            }
        }
        if let Some((previous, _)) = kept.last() {
            if *t < *previous {
                return Err(RecordingError::StampsBackwards {
                    stream: stream.to_owned(),
                    index,
                    stamp: *t,
                    previous: *previous,
                });
            }
            if *t == *previous {
                duplicates += 1;
                continue;
            }
        }
        kept.push((*t, *values));
    }
    let mut periods: Vec<f64> = kept.windows(2).map(|pair| pair[1].0 - pair[0].0).collect();
    let max_period = periods.iter().copied().fold(0.0, f64::max);
    let median_period = if periods.is_empty() {
        0.0
    } else {
        let middle = periods.len() / 2;
        *periods.select_nth_unstable_by(middle, f64::total_cmp).1
    };
    let stats = StreamStats {
        samples: samples.len(),
        duplicates,
        first: kept.first().map_or(0.0, |s| s.0),
        last: kept.last().map_or(0.0, |s| s.0),
        median_period,
        max_period,
    };
    Ok((kept, stats))
}

/// Splits the poses into segments `(first, last)` (indices, inclusive) at every gap longer
/// than `gap_limit`, recording each gap.
fn pose_segments(
    poses: &[(f64, [f64; 3])],
    gap_limit: f64,
    gaps: &mut Vec<Gap>,
) -> Vec<(usize, usize)> {
    let mut segments = Vec::new();
    let mut segment_start = 0;
    for index in 1..poses.len() {
        if poses[index].0 - poses[index - 1].0 > gap_limit {
            gaps.push(Gap {
                stream: "pose",
                start: poses[index - 1].0,
                end: poses[index].0,
            });
            segments.push((segment_start, index - 1));
            segment_start = index;
        }
    }
    segments.push((segment_start, poses.len() - 1));
    segments
}

/// Until when each command is in force: until the next command, or `hold` (one median period,
/// at most a gap) when the next is missing or beyond a gap, which is recorded.
fn command_lifetimes(
    commands: &[(f64, [f64; 2])],
    gap_limit: f64,
    hold: f64,
    gaps: &mut Vec<Gap>,
) -> Vec<f64> {
    commands
        .iter()
        .enumerate()
        .map(|(index, &(t, _))| match commands.get(index + 1) {
            Some(next) if next.0 - t <= gap_limit => next.0,
            Some(next) => {
                gaps.push(Gap {
                    stream: "command",
                    start: t,
                    end: next.0,
                });
                t + hold
            }
            None => t + hold,
        })
        .collect()
}

/// The pose at each of the `steps + 1` grid times `start + k dt` of one segment, interpolated
/// linearly between the samples around it (yaw already unwrapped).
fn interpolated_poses(
    segment: &[(f64, [f64; 3])],
    start: f64,
    steps: usize,
    dt: f64,
) -> Vec<[f64; 3]> {
    let last = segment.len() - 1;
    let mut outputs = Vec::with_capacity(steps + 1);
    let mut cursor = 0;
    for k in 0..=steps {
        let t = start + k as f64 * dt;
        while cursor + 1 < last && segment[cursor + 1].0 <= t {
            cursor += 1;
        }
        let (t0, p0) = segment[cursor];
        let pose = if cursor == last || t <= t0 {
            p0
        } else {
            let (t1, p1) = segment[cursor + 1];
            let weight = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
            [
                p0[0] + weight * (p1[0] - p0[0]),
                p0[1] + weight * (p1[1] - p0[1]),
                p0[2] + weight * (p1[2] - p0[2]),
            ]
        };
        outputs.push(pose);
    }
    outputs
}

/// The steps of one segment's grid, and the tolerance on time comparisons.
#[derive(Clone, Copy)]
struct StepGrid {
    start: f64,
    steps: usize,
    dt: f64,
    epsilon: f64,
}

/// The command in force at the middle of every step of `grid` (with its index), or `None`
/// where none is valid. Segments come in time order, so `cursor` over the commands only moves
/// forward, across calls.
fn commands_at_midpoints(
    commands: &[(f64, [f64; 2])],
    valid_until: &[f64],
    grid: &StepGrid,
    cursor: &mut usize,
) -> Vec<Option<(usize, [f64; 2])>> {
    let mut inputs = Vec::with_capacity(grid.steps);
    for k in 0..grid.steps {
        let middle = grid.start + (k as f64 + 0.5) * grid.dt;
        while *cursor + 1 < commands.len() && commands[*cursor + 1].0 <= middle + grid.epsilon {
            *cursor += 1;
        }
        let (t_command, value) = commands[*cursor];
        let valid = t_command <= middle + grid.epsilon && middle <= valid_until[*cursor];
        inputs.push(valid.then_some((*cursor, value)));
    }
    inputs
}

/// Resamples poses and commands onto a uniform grid (see the module documentation).
///
/// `pose_stream` and `command_stream` name the streams in errors and the report (a topic, or
/// `csv`). Each run's grid starts at the first pose after a gap (or the first pose), so that
/// grid times are pose stamps plus whole steps.
///
/// # Errors
/// [`RecordingError::InvalidSetting`] for a bad configuration, and naming `dt` for a grid finer
/// than the stamps can carry ([`ResampleConfig::check_stamp_resolution`]) or with more steps
/// than [`ResampleConfig::MAX_RUN_STEPS`] in one stretch of poses or
/// [`ResampleConfig::MAX_TOTAL_STEPS`] in all; [`RecordingError::NonFinite`]
/// and [`RecordingError::StampsBackwards`] naming the stream and sample;
/// [`RecordingError::Empty`] when a stream has no sample; [`RecordingError::NoRuns`] when no
/// stretch of at least two grid samples has both a pose and a command.
pub fn resample(
    pose_stream: &str,
    poses: &[TimedPose],
    command_stream: &str,
    commands: &[TimedCommand],
    config: &ResampleConfig,
) -> Result<(Dataset, ResampleSummary), RecordingError> {
    config.validate()?;
    let pose_samples: Vec<Sample<3>> = poses.iter().map(|p| (p.t, [p.x, p.y, p.yaw])).collect();
    let command_samples: Vec<Sample<2>> = commands.iter().map(|c| (c.t, [c.v, c.delta])).collect();
    let (mut pose_kept, pose_stats) =
        validate_stream(pose_stream, &pose_samples, ["x", "y", "yaw"])?;
    let (command_kept, command_stats) =
        validate_stream(command_stream, &command_samples, ["v", "delta"])?;
    if pose_kept.is_empty() {
        return Err(RecordingError::Empty {
            reason: format!("no pose sample in {pose_stream}"),
        });
    }
    if command_kept.is_empty() {
        return Err(RecordingError::Empty {
            reason: format!("no command sample in {command_stream}"),
        });
    }
    let largest_stamp = [
        pose_stats.first,
        pose_stats.last,
        command_stats.first,
        command_stats.last,
    ]
    .into_iter()
    .fold(0.0, |largest: f64, t| largest.max(t.abs()));
    config.check_stamp_resolution(largest_stamp)?;
    // Continuous yaw, so that interpolation between -pi + e and pi - e goes the short way.
    for index in 1..pose_kept.len() {
        let previous = pose_kept[index - 1].1[2];
        pose_kept[index].1[2] = unwrap_angle(previous, pose_kept[index].1[2]);
    }

    let gap_limit = config.gap_limit();
    let mut gaps = Vec::new();
    let pose_segments = pose_segments(&pose_kept, gap_limit, &mut gaps);
    let hold = command_stats.median_period.min(gap_limit);
    let command_valid_until = command_lifetimes(&command_kept, gap_limit, hold, &mut gaps);
    let cut = cut_into_runs(
        &pose_kept,
        &pose_segments,
        &command_kept,
        &command_valid_until,
        config.dt,
    )?;
    let dropped_poses = cut.pose_used.iter().filter(|used| !**used).count() + pose_stats.duplicates;
    let dropped_commands =
        cut.command_used.iter().filter(|used| !**used).count() + command_stats.duplicates;
    if cut.runs.is_empty() {
        return Err(RecordingError::NoRuns {
            reason: format!(
                "poses {:.3} s to {:.3} s, commands {:.3} s to {:.3} s, dt {} s, {} gap(s) over {} steps",
                pose_stats.first,
                pose_stats.last,
                command_stats.first,
                command_stats.last,
                config.dt,
                gaps.len(),
                config.max_gap_steps
            ),
        });
    }
    let summary = ResampleSummary {
        config: *config,
        pose: pose_stats,
        command: command_stats,
        gaps,
        runs: cut.spans,
        dropped_poses,
        dropped_commands,
    };
    Ok((Dataset { runs: cut.runs }, summary))
}

/// The runs cut from the pose segments, and which samples of each stream they use.
struct RunCut {
    runs: Vec<Run>,
    spans: Vec<RunSpan>,
    pose_used: Vec<bool>,
    command_used: Vec<bool>,
}

impl RunCut {
    /// Adds the runs of one segment (its poses start at index `first`): maximal stretches of
    /// the grid's steps with a command, and marks the samples they use.
    fn add_runs_of_segment(
        &mut self,
        segment: &[Sample<3>],
        first: usize,
        outputs: &[[f64; 3]],
        inputs: &[Option<(usize, [f64; 2])>],
        grid: &StepGrid,
    ) {
        let StepGrid {
            start,
            steps,
            dt,
            epsilon,
        } = *grid;
        let mut k = 0;
        while k < steps {
            if inputs[k].is_none() {
                k += 1;
                continue;
            }
            let run_first = k;
            while k < steps && inputs[k].is_some() {
                k += 1;
            }
            let run_inputs = inputs[run_first..k]
                .iter()
                .flatten()
                .map(|(index, value)| {
                    self.command_used[*index] = true;
                    value.to_vec()
                })
                .collect();
            let (run_start, run_end) = (start + run_first as f64 * dt, start + k as f64 * dt);
            let pose_used = &mut self.pose_used[first..first + segment.len()];
            for (used, (t, _)) in pose_used.iter_mut().zip(segment) {
                if *t >= run_start - epsilon && *t <= run_end + epsilon {
                    *used = true;
                }
            }
            self.runs.push(Run {
                dt,
                outputs: outputs[run_first..=k].iter().map(|p| p.to_vec()).collect(),
                inputs: run_inputs,
            });
            self.spans.push(RunSpan {
                start: run_start,
                samples: k - run_first + 1,
            });
        }
    }
}

/// The number of grid steps of each pose segment, checked against
/// [`ResampleConfig::MAX_RUN_STEPS`] per segment and [`ResampleConfig::MAX_TOTAL_STEPS`] in
/// all before any grid is allocated.
fn segment_steps(
    poses: &[Sample<3>],
    pose_segments: &[(usize, usize)],
    dt: f64,
    epsilon: f64,
) -> Result<Vec<usize>, RecordingError> {
    let too_many_steps = |reason| RecordingError::InvalidSetting {
        name: "dt",
        value: dt,
        reason,
    };
    let mut total = 0usize;
    let mut steps_of_segments = Vec::with_capacity(pose_segments.len());
    for &(first, last) in pose_segments {
        let span = poses[last].0 - poses[first].0;
        let steps = ((span + epsilon) / dt).floor();
        // Compared as a float before the cast, which would saturate an infinite or huge count.
        if !steps.is_finite() || steps > ResampleConfig::MAX_RUN_STEPS as f64 {
            return Err(too_many_steps(
                "gives a stretch of poses without a gap more than 1000000 grid steps (or a \
                 count that is not finite), the most a run takes (as the scenario loader caps a \
                 run); use a coarser dt or a smaller max_gap_steps",
            ));
        }
        let steps = steps as usize;
        total += steps;
        if total > ResampleConfig::MAX_TOTAL_STEPS {
            return Err(too_many_steps(
                "gives the recording more than 10000000 grid steps in all (ten runs of the \
                 longest, about 1 GB of data set); use a coarser dt",
            ));
        }
        steps_of_segments.push(steps);
    }
    Ok(steps_of_segments)
}

/// Puts each pose segment on its grid of step `dt` and cuts it into runs: maximal stretches of
/// steps with a valid command at the step's midpoint.
///
/// # Errors
/// [`RecordingError::InvalidSetting`] naming `dt` when the grid would be too large
/// ([`segment_steps`]).
fn cut_into_runs(
    poses: &[Sample<3>],
    pose_segments: &[(usize, usize)],
    commands: &[Sample<2>],
    command_valid_until: &[f64],
    dt: f64,
) -> Result<RunCut, RecordingError> {
    let epsilon = time_tolerance(dt);
    let steps_of_segments = segment_steps(poses, pose_segments, dt, epsilon)?;
    let mut cut = RunCut {
        runs: Vec::new(),
        spans: Vec::new(),
        pose_used: vec![false; poses.len()],
        command_used: vec![false; commands.len()],
    };
    let mut command_cursor = 0usize;
    for (&(first, last), &steps) in pose_segments.iter().zip(&steps_of_segments) {
        let start = poses[first].0;
        if steps == 0 {
            continue;
        }
        let grid = StepGrid {
            start,
            steps,
            dt,
            epsilon,
        };
        let outputs = interpolated_poses(&poses[first..=last], start, steps, dt);
        let inputs =
            commands_at_midpoints(commands, command_valid_until, &grid, &mut command_cursor);
        cut.add_runs_of_segment(&poses[first..=last], first, &outputs, &inputs, &grid);
    }
    // Commands stamped inside a run are part of it even when another one is in force at every
    // step midpoint (a command stream faster than the grid).
    for (used, (t, _)) in cut.command_used.iter_mut().zip(commands) {
        *used |= cut.spans.iter().any(|span| {
            *t >= span.start - epsilon
                && *t <= span.start + (span.samples - 1) as f64 * dt + epsilon
        });
    }
    Ok(cut)
}
