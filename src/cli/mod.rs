//! One module per subcommand: its clap arguments and its `run`.

pub mod eval;
pub mod fk;
pub mod info;
