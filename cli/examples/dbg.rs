use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_operators::memory::{Memory, MemoryParams};
use jointplan_operators::odometry::{Odometry, OdometryParams, Posed};
fn main() {
    let sim = simulate(&SimConfig::trial(1, 0)).unwrap();
    let mut odo = Odometry::new(OdometryParams::default());
    let mut mem = Memory::new(MemoryParams::default());
    let t0 = sim.observations[0].t_ns;
    let mut last: std::collections::HashMap<String, (f64, f64, Option<(f64, f64)>)> = Default::default();
    for (o, tr) in sim.observations.iter().zip(&sim.truth) {
        let pose = odo.pose_of(o);
        let p = mem.perceive(Posed { pose: pose.clone(), detections: o.detections.clone() });
        let b = p.percepts.iter().find(|q| q.object_id == "box1" && q.in_view).map(|q| (q.x, q.y));
        let t = (o.t_ns - t0) as f64 * 1e-9;
        if let Some((x0, y0, b0)) = last.get(&o.robot) {
            if (130.0..170.0).contains(&t) && o.robot == "r2" {
                let rd = (pose.x - x0).hypot(pose.y - y0);
                let bd = match (b, b0) { (Some(b), Some(b0)) => format!("{:.3}", (b.0 - b0.0).hypot(b.1 - b0.1)), _ => "-".into() };
                let dist = b.map(|b| format!("{:.2}", (b.0 - pose.x).hypot(b.1 - pose.y))).unwrap_or("-".into());
                println!("{t:6.1} {:8} robot {rd:.3} box {bd} dist {dist}", tr.action.as_str());
            }
        }
        last.insert(o.robot.clone(), (pose.x, pose.y, b));
    }
}
