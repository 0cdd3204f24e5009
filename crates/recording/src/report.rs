//! What an import read and produced: a plain struct, and its text form for the command line.

use crate::resample::{ResampleSummary, StreamStats};
use std::fmt;

/// Where a stream's stamps came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampSource {
    /// The message header's stamp.
    Header,
    /// The bag's log (receive) time, for messages without a header or with a zero stamp.
    LogTime,
    /// Header stamps for some messages, log time for others (zero stamps).
    Mixed,
    /// A CSV time column.
    Column,
}

impl fmt::Display for StampSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Header => "header stamps",
            Self::LogTime => "log time",
            Self::Mixed => "header stamps and log time",
            Self::Column => "time column",
        })
    }
}

/// One topic of a bag: name, message type (schema name) and message count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicCount {
    /// Topic name.
    pub topic: String,
    /// Schema name, empty when the channel has none.
    pub message_type: String,
    /// Messages on the topic.
    pub messages: usize,
}

/// One stream the data set is made from.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamReport {
    /// Topic name, or the CSV columns.
    pub name: String,
    /// Message type, or `csv`.
    pub message_type: String,
    /// Where the stamps came from.
    pub stamps: StampSource,
    /// Statistics of the stamps.
    pub stats: StreamStats,
}

/// What an import read and produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportReport {
    /// Every topic in the bag (empty for a CSV).
    pub topics: Vec<TopicCount>,
    /// The pose stream.
    pub pose: StreamReport,
    /// The command stream.
    pub command: StreamReport,
    /// Gaps, runs and dropped samples.
    pub resample: ResampleSummary,
}

impl ImportReport {
    /// First stamp of either stream, s: the origin of the times printed.
    pub fn origin(&self) -> f64 {
        self.pose.stats.first.min(self.command.stats.first)
    }

    /// From the first to the last stamp of either stream, s.
    pub fn duration(&self) -> f64 {
        self.pose.stats.last.max(self.command.stats.last) - self.origin()
    }

    /// Total samples over the runs.
    pub fn samples(&self) -> usize {
        self.resample.runs.iter().map(|run| run.samples).sum()
    }
}

/// Gaps and runs listed one a line; the rest are summed up in one line (a long recording has
/// a gap between every drive).
const LISTED: usize = 5;

/// The smallest and largest of `values`, `None` when there are none.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |range, value| match range {
        None => Some((value, value)),
        Some((low, high)) => Some((low.min(value), high.max(value))),
    })
}

fn stream_line(f: &mut fmt::Formatter<'_>, role: &str, stream: &StreamReport) -> fmt::Result {
    let stats = &stream.stats;
    writeln!(
        f,
        "{role:<8} {} ({}): {} messages, {:.2} Hz, period median {:.4} s, max {:.4} s, {} duplicate stamps, {}",
        stream.name,
        stream.message_type,
        stats.samples,
        stats.rate_hz(),
        stats.median_period,
        stats.max_period,
        stats.duplicates,
        stream.stamps
    )
}

impl fmt::Display for ImportReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.topics.is_empty() {
            writeln!(f, "topics:")?;
            for topic in &self.topics {
                writeln!(
                    f,
                    "  {} ({}): {} messages",
                    topic.topic,
                    if topic.message_type.is_empty() {
                        "no schema"
                    } else {
                        &topic.message_type
                    },
                    topic.messages
                )?;
            }
        }
        stream_line(f, "pose", &self.pose)?;
        stream_line(f, "command", &self.command)?;
        let origin = self.origin();
        let summary = &self.resample;
        writeln!(
            f,
            "duration {:.3} s; grid dt {} s, gaps over {} steps ({:.3} s) split runs",
            self.duration(),
            summary.config.dt,
            summary.config.max_gap_steps,
            summary.config.gap_limit()
        )?;
        writeln!(f, "gaps: {}", summary.gaps.len())?;
        for gap in summary.gaps.iter().take(LISTED) {
            writeln!(
                f,
                "  {} {:.3} s to {:.3} s ({:.3} s)",
                gap.stream,
                gap.start - origin,
                gap.end - origin,
                gap.end - gap.start
            )?;
        }
        if let Some((shortest, longest)) = range(
            summary
                .gaps
                .iter()
                .skip(LISTED)
                .map(|gap| gap.end - gap.start),
        ) {
            writeln!(
                f,
                "  ... {} more, {shortest:.3} s to {longest:.3} s long",
                summary.gaps.len() - LISTED
            )?;
        }
        writeln!(
            f,
            "runs: {} ({} samples)",
            summary.runs.len(),
            self.samples()
        )?;
        for (index, run) in summary.runs.iter().enumerate().take(LISTED) {
            writeln!(
                f,
                "  run {index}: from {:.3} s, {} samples ({:.3} s)",
                run.start - origin,
                run.samples,
                (run.samples - 1) as f64 * summary.config.dt
            )?;
        }
        if let Some((fewest, most)) = range(
            summary
                .runs
                .iter()
                .skip(LISTED)
                .map(|run| run.samples as f64),
        ) {
            writeln!(
                f,
                "  ... {} more, {fewest} to {most} samples each",
                summary.runs.len() - LISTED
            )?;
        }
        write!(
            f,
            "dropped: {} pose and {} command samples (outside every run, or duplicate stamps)",
            summary.dropped_poses, summary.dropped_commands
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::resample::{Gap, ResampleConfig, RunSpan};

    fn report(gaps: usize, runs: usize) -> ImportReport {
        let stats = StreamStats {
            samples: 100,
            duplicates: 0,
            first: 10.0,
            last: 20.0,
            median_period: 0.1,
            max_period: 0.3,
        };
        let stream = |name: &str| StreamReport {
            name: name.to_owned(),
            message_type: "csv".to_owned(),
            stamps: StampSource::Column,
            stats,
        };
        ImportReport {
            topics: Vec::new(),
            pose: stream("x,y,yaw"),
            command: stream("v,delta"),
            resample: ResampleSummary {
                config: ResampleConfig {
                    dt: 0.1,
                    max_gap_steps: 5,
                },
                pose: stats,
                command: stats,
                gaps: (0..gaps)
                    .map(|i| Gap {
                        stream: "pose",
                        start: 11.0 + i as f64,
                        end: 11.6 + i as f64 + 0.1 * i as f64,
                    })
                    .collect(),
                runs: (0..runs)
                    .map(|i| RunSpan {
                        start: 10.0 + i as f64,
                        samples: 3 + i,
                    })
                    .collect(),
                dropped_poses: 0,
                dropped_commands: 0,
            },
        }
    }

    /// Up to five gaps and runs are listed; beyond that one line gives how many more there
    /// are and their range.
    #[test]
    fn long_lists_of_gaps_and_runs_are_summed_up() {
        let short = report(2, 3).to_string();
        assert!(short.contains("gaps: 2\n  pose 1.000 s to 1.600 s (0.600 s)\n"));
        assert!(short.contains("  run 2: from 2.000 s, 5 samples (0.400 s)\ndropped"));
        assert!(!short.contains("more"), "{short}");
        let long = report(8, 9).to_string();
        assert_eq!(long.matches("\n  pose ").count(), 5, "{long}");
        assert!(
            long.contains("  ... 3 more, 1.100 s to 1.300 s long\n"),
            "{long}"
        );
        assert_eq!(long.matches("\n  run ").count(), 5, "{long}");
        assert!(
            long.contains("  ... 4 more, 8 to 11 samples each\n"),
            "{long}"
        );
    }
}
