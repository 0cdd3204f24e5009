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
        for gap in &summary.gaps {
            writeln!(
                f,
                "  {} {:.3} s to {:.3} s ({:.3} s)",
                gap.stream,
                gap.start - origin,
                gap.end - origin,
                gap.end - gap.start
            )?;
        }
        writeln!(
            f,
            "runs: {} ({} samples)",
            summary.runs.len(),
            self.samples()
        )?;
        for (index, run) in summary.runs.iter().enumerate() {
            writeln!(
                f,
                "  run {index}: from {:.3} s, {} samples ({:.3} s)",
                run.start - origin,
                run.samples,
                (run.samples - 1) as f64 * summary.config.dt
            )?;
        }
        write!(
            f,
            "dropped: {} pose and {} command samples (outside every run, or duplicate stamps)",
            summary.dropped_poses, summary.dropped_commands
        )
    }
}
