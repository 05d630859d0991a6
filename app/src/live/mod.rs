//! The live service: a fleet streams observations over Zenoh, `serve` keeps its
//! plan, `watch` follows the plan from any moment on, `publish` plays a file or a
//! simulated team onto the network.
//!
//! ```text
//!  robots (publish, or any Zenoh client)                 supervisors (watch)
//!  ─ jointplan/<fleet>/robots/<r>/observation ─┐      ┌─ get  .../plan/snapshot
//!  ─ jointplan/<fleet>/robots/<r>  (token)  ───┤      ├─ sub  .../plan/revisions
//!                                              ▼      ├─ sub  .../plan/progress
//!   zenoh callbacks ─► Inbound queue ─► Ingest ─► SourceItem ─► dataflows::run
//!   (bounded per robot)       (checks, frontier,          │ (worker 0: LiveSink)
//!                              join/leave, idle)          ▼
//!                                              Published: seq, plan ─► zenoh
//! ```
//!
//! The frontier of the input is the minimum, over robots that are up, of the last
//! time each sent: a robot that left, or was silent for the idle timeout, does not
//! hold it; a robot that joined and has sent nothing yet holds it where it is.
//! Revisions are numbered from 1 without gaps; a snapshot names the last number it
//! includes, so a supervisor that takes it and then applies every later revision
//! holds the plan of one that watched from the start.

pub mod bench;
pub mod log;
pub mod publish;
mod routes;
pub mod serve;
pub mod session;
pub mod watch;

/// The per-robot ledger and frontier of the server (a pure state machine, in
/// `jointplan-dataflows` so it can be tested and fuzzed without a network).
pub use jointplan_dataflows::ingest;
/// The JSON messages of the plan channels.
pub use jointplan_schemas::live as messages;
/// The key space of a fleet.
pub use jointplan_schemas::live::keys;
