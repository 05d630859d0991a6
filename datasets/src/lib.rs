//! Datasets of jointplan: the search-and-rescue demonstration simulator, and the
//! small deterministic random number generator it runs on.
//!
//! [`sim::simulate`] reproduces the demonstration the method was shown on: two
//! teleoperated differential-drive robots leave the base, search for a box, push it
//! together to the destination, and dock again, each logging an observation every
//! 0.5 s. The ground truth of who did what, and with whom, comes back separately as
//! [`sim::TruthRow`]s, never inside the observations.
//!
//! ```
//! use jointplan_datasets::sim::{simulate, write_truth_csv, SimConfig};
//!
//! let sim = simulate(&SimConfig::trial(1, 0)).unwrap();
//! let r1 = sim.observations.iter().filter(|o| o.robot == "r1").count();
//! assert_eq!(r1, 502);
//! let mut csv = Vec::new();
//! write_truth_csv(&mut csv, &sim.truth).unwrap();
//! assert!(csv.starts_with(b"robot,t_ns,action,group\n"));
//! ```
#![warn(missing_docs)]

pub mod eval;
pub mod families;
pub mod mrclam;
pub mod rng;
pub mod sim;

pub use sim::{simulate, SimConfig, SimError, Simulation, TruthRow};
