//! jointplan's runs as a library, shared by the command-line tool and the tests:
//! file sources for the pipeline ([`source`]) and the live service over Zenoh
//! ([`live`]: `serve`, `publish`, `watch`).

pub mod families;
pub mod live;
pub mod output;
pub mod source;
pub mod viewers;
