//! jointplan's runs as a library, shared by the command-line tool and the tests:
//! file sources for the pipeline ([`source`]), the replay of a file or an MRCLAM
//! folder ([`replay`]), the fleet bench ([`fleets`]), and the live service over Zenoh ([`live`]: `serve`,
//! `publish`, `watch`) with its viewers ([`viewers`]).

pub mod families;
pub mod fleets;
pub mod live;
pub mod output;
pub mod progress;
pub mod replay;
pub mod source;
pub mod viewers;
