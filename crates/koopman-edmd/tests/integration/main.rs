//! The integration tests of `koopman-edmd`, one binary: a module per area (the public API,
//! stability, exact input rows, model files).

mod common;
mod constrained_least_squares;
mod constrained_optimum;
mod exact_input_rows;
mod model_file_mutations;
mod model_json_script;
mod public_api;
mod stability;
