//! jointplan's integration tests, built into one binary: whole pipelines on simulated
//! trials (quality against ground truth, incremental against batch, one worker
//! against several, two processes over loopback TCP, revisions against snapshots, bad
//! input, exported streams named as the input named them), every type that crosses workers through timely's serializer, real files
//! from `../shared/datasets` (ROS 2 bags, MRCLAM), and ROS 2 bags written by
//! jointplan's own CDR encoder.

mod bad_input;
mod cluster;
mod exports;
mod fuzz;
mod incremental;
mod live;
mod mrclam;
mod quality;
mod real_bags;
mod ros2;
mod truth_isolation;
mod viewers;
mod wire;
