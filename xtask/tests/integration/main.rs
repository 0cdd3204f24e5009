//! The integration tests of the `xtask` commands, one binary: a module per command family
//! (the CLI, imports, the fixtures' freshness, settings and outputs refused before the work),
//! and the scratch folder they run in.

mod cli;
mod fixtures_fresh;
mod import_cli;
mod refused_early;
mod scratch;
