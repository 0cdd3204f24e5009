//! The integration tests of the `xtask` commands, one binary: a module per command family
//! (the CLI, imports, the fixtures' freshness).

mod cli;
mod fixtures_fresh;
mod import_cli;
