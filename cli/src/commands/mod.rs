//! One module per subcommand.

pub mod bench;
pub mod convert;
pub mod demo;
pub mod eval;
pub mod input_args;
pub mod inspect;
pub mod live;
pub mod pipeline_args;
pub mod replay;
pub mod report;
pub mod simulate;
pub mod topics;
pub mod viewer_args;
