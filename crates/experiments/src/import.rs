//! A recording file imported as a data set: its format told from the name (or given), the
//! `.mcap` file of a rosbag2 folder found, the file read and handed to
//! [`tracking::recording`]'s importers. What `cargo xtask import` runs.

use crate::{ExperimentsError, StepContext};
use std::path::{Path, PathBuf};
use tracking::recording::{
    BagImportConfig, ColumnMapping, Import, ResampleConfig, TwistAngular, check_twist_options,
    import_csv, import_mcap,
};

/// A recording's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingFormat {
    /// A rosbag2 MCAP bag (a `.mcap` file or the folder holding one).
    Mcap,
    /// A logger's CSV file.
    Csv,
}

impl RecordingFormat {
    /// `given` (`mcap` or `csv`) when there is one, else told from `input`: a folder is a
    /// rosbag2 bag, otherwise the file's extension decides.
    ///
    /// # Errors
    /// An unknown `given`, or a name that says neither.
    pub fn of(input: &Path, given: Option<&str>) -> Result<Self, ExperimentsError> {
        match given {
            Some("mcap") => return Ok(Self::Mcap),
            Some("csv") => return Ok(Self::Csv),
            Some(other) => return Err(unknown_option("--format", other, "expected mcap or csv")),
            None => {}
        }
        if input.is_dir() {
            return Ok(Self::Mcap);
        }
        match input.extension().and_then(|e| e.to_str()) {
            Some("mcap") => Ok(Self::Mcap),
            Some("csv") => Ok(Self::Csv),
            _ => Err(ExperimentsError::UnknownFormat {
                path: input.to_owned(),
            }),
        }
    }
}

fn unknown_option(option: &'static str, value: &str, expected: &'static str) -> ExperimentsError {
    ExperimentsError::UnknownOption {
        option,
        value: value.to_owned(),
        expected,
    }
}

/// What a Twist's `angular.z` is, by its option name: `steering` or `yaw-rate`.
///
/// # Errors
/// Another name.
pub fn parse_twist_angular(text: &str) -> Result<TwistAngular, ExperimentsError> {
    match text {
        "steering" => Ok(TwistAngular::SteeringAngle),
        "yaw-rate" => Ok(TwistAngular::YawRate),
        other => Err(unknown_option(
            "--twist-angular",
            other,
            "expected steering or yaw-rate",
        )),
    }
}

/// The `.mcap` file of a rosbag2 folder (the only one in it), or the path itself.
///
/// # Errors
/// A folder that cannot be read, or holds no or several `.mcap` files.
pub fn mcap_file(input: &Path) -> Result<PathBuf, ExperimentsError> {
    if !input.is_dir() {
        return Ok(input.to_owned());
    }
    let entries = std::fs::read_dir(input).map_err(|source| ExperimentsError::CannotAccess {
        action: "read folder",
        path: input.to_owned(),
        source,
    })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.extension().is_some_and(|e| e == "mcap"))
        .collect();
    found.sort();
    if found.len() == 1 {
        return Ok(found.remove(0));
    }
    Err(ExperimentsError::McapFolder {
        path: input.to_owned(),
        found: found.len(),
    })
}

/// A bag's pose topic when none is given.
pub const DEFAULT_POSE_TOPIC: &str = "/odom";
/// A bag's command topic when none is given.
pub const DEFAULT_COMMAND_TOPIC: &str = "/cmd_vel";
/// A bag's [`RecordingImport::min_speed`] when none is given, m/s.
pub const DEFAULT_MIN_SPEED: f64 = 0.05;

/// How a recording file is read, as the command's options give it: the bag's topics and
/// command reading, or the CSV's columns, and the grid both are resampled onto. `None` is an
/// option not given: a bag's options given for a CSV, or a CSV's for a bag, are refused rather
/// than ignored.
#[derive(Debug, Clone)]
pub struct RecordingImport {
    /// Topic of the pose (a bag's; default [`DEFAULT_POSE_TOPIC`]).
    pub pose_topic: Option<String>,
    /// Topic of the command (a bag's; default [`DEFAULT_COMMAND_TOPIC`]).
    pub command_topic: Option<String>,
    /// What a Twist's `angular.z` is, `steering` or `yaw-rate` ([`parse_twist_angular`]):
    /// required for a Twist or TwistStamped command topic (ROS means a yaw rate, some robots
    /// send the angle), refused for an Ackermann one (`None`: not given).
    pub twist_angular: Option<String>,
    /// Wheelbase, m (needed for a yaw rate).
    pub wheelbase: Option<f64>,
    /// Below this speed (m/s) a yaw rate gives no steering angle (a bag's; default
    /// [`DEFAULT_MIN_SPEED`]).
    pub min_speed: Option<f64>,
    /// CSV column mapping, `key=column` pairs ([`ColumnMapping::parse`]; a CSV's; default: every
    /// key reads the column of its own name).
    pub columns: Option<String>,
    /// The grid both formats are resampled onto.
    pub resample: ResampleConfig,
}

/// The error for `options` given for a recording they do not apply to.
fn not_for(options: &str, recording: &str, what: &str) -> ExperimentsError {
    ExperimentsError::from(tracking::tracking_core::CoreError::InvalidData {
        what: "import options",
        reason: format!(
            "{options} {verb} not apply to {recording} ({what}); drop {options}",
            verb = if options.contains(", ") { "do" } else { "does" }
        ),
    })
}

/// Imports the recording at `input` in `format` (a rosbag2 folder: its one `.mcap` file).
///
/// # Errors
/// A setting that does not parse, a file that cannot be read, or the importer's error after
/// the file's name.
pub fn import_recording(
    input: &Path,
    format: RecordingFormat,
    settings: &RecordingImport,
) -> Result<Import, ExperimentsError> {
    let cannot_read = |path: &Path| {
        let path = path.to_owned();
        move |source| ExperimentsError::CannotAccess {
            action: "read",
            path,
            source,
        }
    };
    match format {
        RecordingFormat::Mcap => {
            if settings.columns.is_some() {
                return Err(not_for(
                    "--columns",
                    "an MCAP bag",
                    "a CSV's column mapping; a bag's messages are read by --pose-topic and \
                     --command-topic",
                ));
            }
            let path = mcap_file(input)?;
            let bytes = std::fs::read(&path).map_err(cannot_read(&path))?;
            let stated = settings
                .twist_angular
                .as_deref()
                .map(parse_twist_angular)
                .transpose()?;
            let config = BagImportConfig {
                pose_topic: settings
                    .pose_topic
                    .clone()
                    .unwrap_or_else(|| DEFAULT_POSE_TOPIC.to_owned()),
                command_topic: settings
                    .command_topic
                    .clone()
                    .unwrap_or_else(|| DEFAULT_COMMAND_TOPIC.to_owned()),
                // Not stated, it is read only for a Twist, which the check below refuses.
                twist_angular: stated.unwrap_or_default(),
                wheelbase: settings.wheelbase,
                min_speed: settings.min_speed.unwrap_or(DEFAULT_MIN_SPEED),
                resample: settings.resample,
            };
            let import = import_mcap(&bytes, &config).step(|| path.display().to_string())?;
            // The command topic's type is known once the bag is read.
            check_twist_options(&import.report.command, stated, settings.wheelbase)
                .step(|| path.display().to_string())?;
            Ok(import)
        }
        RecordingFormat::Csv => {
            // A CSV's delta column is read as the steering angle and its columns by name: a
            // bag's option would be ignored in silence (the misreading the bag's check
            // refuses).
            let bag_options = [
                ("--pose-topic", settings.pose_topic.is_some()),
                ("--command-topic", settings.command_topic.is_some()),
                ("--twist-angular", settings.twist_angular.is_some()),
                ("--wheelbase", settings.wheelbase.is_some()),
                ("--min-speed", settings.min_speed.is_some()),
            ];
            let given: Vec<&str> = bag_options
                .iter()
                .filter(|(_, given)| *given)
                .map(|(name, _)| *name)
                .collect();
            if !given.is_empty() {
                let options = given.join(", ");
                return Err(not_for(
                    &options,
                    "a CSV",
                    "a bag's options: a CSV's columns are named by --columns and its delta \
                     column is read as the steering angle, rad",
                ));
            }
            let mapping = ColumnMapping::parse(settings.columns.as_deref().unwrap_or(""))?;
            let file = std::fs::File::open(input).map_err(cannot_read(input))?;
            import_csv(std::io::BufReader::new(file), &mapping, &settings.resample)
                .step(|| input.display().to_string())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh scratch folder for one test.
    fn scratch(case: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("experiments-import-{case}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        dir
    }

    #[test]
    fn the_format_is_given_or_told_from_the_name() {
        let csv = Path::new("drive.csv");
        assert_eq!(
            RecordingFormat::of(csv, None).ok(),
            Some(RecordingFormat::Csv)
        );
        assert_eq!(
            RecordingFormat::of(Path::new("bag.mcap"), None).ok(),
            Some(RecordingFormat::Mcap)
        );
        assert_eq!(
            RecordingFormat::of(csv, Some("mcap")).ok(),
            Some(RecordingFormat::Mcap)
        );
        let unknown = RecordingFormat::of(csv, Some("bag")).expect_err("unknown format");
        assert_eq!(
            unknown.to_string(),
            "unknown --format \"bag\" (expected mcap or csv)"
        );
        let unnamed = RecordingFormat::of(Path::new("drive.txt"), None).expect_err("no format");
        assert!(unnamed.to_string().contains("drive.txt"), "{unnamed}");
        assert!(matches!(
            parse_twist_angular("yaw-rate"),
            Ok(TwistAngular::YawRate)
        ));
        assert!(parse_twist_angular("angle").is_err());
    }

    #[test]
    fn a_rosbag_folder_must_hold_exactly_one_mcap_file() {
        let dir = scratch("folder");
        let none = mcap_file(&dir).expect_err("empty folder");
        assert!(none.to_string().ends_with("holds no .mcap file"), "{none}");
        std::fs::write(dir.join("a.mcap"), b"").expect("write");
        std::fs::write(dir.join("metadata.yaml"), b"").expect("write");
        assert_eq!(mcap_file(&dir).ok(), Some(dir.join("a.mcap")));
        assert_eq!(
            RecordingFormat::of(&dir, None).ok(),
            Some(RecordingFormat::Mcap)
        );
        std::fs::write(dir.join("b.mcap"), b"").expect("write");
        let two = mcap_file(&dir).expect_err("two bags");
        assert!(two.to_string().contains("holds 2 .mcap files"), "{two}");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }
}
