use agent::manual::manual_joint_action;
use env_server::PredatorPrey;
use protocol::{Action, WorldConfig};

#[test]
fn manual_debug() {
    let cfg = WorldConfig::default();
    let mut w = PredatorPrey::new(&cfg, 5);
    w.reset_random();
    for t in 0..40 {
        let obs = w.observe(0);
        let j = manual_joint_action(&obs, cfg.grid());
        let acts: Vec<Action> = j[..2].to_vec();
        println!("t={t} prey={:?} preds={:?} acts={:?}", w.prey(), w.predators(), acts);
        let o = w.step(&acts);
        if o.done { println!("done"); break; }
    }
}
