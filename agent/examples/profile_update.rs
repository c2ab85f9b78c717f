// Temporary: where the time of one update goes.
use rally_agent::a3c::{compute_gradients, A3cConfig, Rollout, RolloutStep};
use rally_agent::model::*;
use rally_agent::Action;
use tch::{Device, Kind, Tensor};

fn cpu_ns() -> u64 {
    #[repr(C)]
    struct Ts { s: i64, n: i64 }
    extern "C" { fn clock_gettime(c: i32, t: *mut Ts) -> i32; }
    let mut t = Ts { s: 0, n: 0 };
    unsafe { clock_gettime(3, &mut t) };
    t.s as u64 * 1_000_000_000 + t.n as u64
}

fn main() {
    tch::set_num_threads(1);
    for enc in [EncoderKind::Mnih, EncoderKind::Paper] {
        let cfg = ModelConfig::new(enc, HeadKind::Discrete);
        let mut m = ActorCritic::new(&cfg, Device::Cpu);
        let obs = |k: u32| Observation { image: vec![(k * 7) as u8; cfg.image_bytes()], speed_mps: 3.0, prev_action: Some(Action::Class(k)) };
        let rollout = Rollout { initial_state: m.initial_state(), steps: (0..5).map(|k| RolloutStep { observation: obs(k), action: Action::Class(k), reward: 1.0 }).collect(), bootstrap: Some(obs(9)) };
        let o: Vec<&Observation> = rollout.steps.iter().map(|s| &s.observation).collect();
        let n = 40;
        let time = |name: &str, f: &mut dyn FnMut()| {
            for _ in 0..3 { f(); }
            let t = cpu_ns();
            for _ in 0..n { f(); }
            println!("{:6} {:28} {:8.3} ms", enc.name(), name, (cpu_ns() - t) as f64 / n as f64 / 1e6);
        };
        time("images_tensor", &mut || { let _ = m.images_tensor(&o.iter().map(|x| x.image.as_slice()).collect::<Vec<_>>()).unwrap(); });
        let imgs = m.images_tensor(&o.iter().map(|x| x.image.as_slice()).collect::<Vec<_>>()).unwrap();
        time("encode (grad)", &mut || { let _ = m.encode(&imgs); });
        time("encode fwd+bwd", &mut || { let f = m.encode(&imgs); f.sum(Kind::Float).backward(); });
        time("unroll (grad)", &mut || { let _ = m.unroll(&o, &rollout.initial_state).unwrap(); });
        time("unroll fwd+bwd", &mut || { let u = m.unroll(&o, &rollout.initial_state).unwrap(); (u.values.sum(Kind::Float) + u.policy.sum(Kind::Float)).backward(); });
        time("unroll no_grad 1", &mut || { tch::no_grad(|| { let _ = m.unroll(&o[..1], &rollout.initial_state).unwrap(); }); });
        let feats = m.encode(&imgs).detach();
        let x = Tensor::cat(&[feats, m.extras_tensor(&o)], 1);
        time("lstm 5 steps fwd+bwd", &mut || {
            let mut s = rollout.initial_state.clone();
            let mut hs = vec![];
            for t in 0..5 { s = m.lstm_step(&x.narrow(0, t, 1), &s); hs.push(s.h.shallow_clone()); }
            Tensor::cat(&hs, 0).sum(Kind::Float).backward();
        });
        time("compute_gradients", &mut || { let _ = compute_gradients(&mut m, &rollout, &A3cConfig::default()).unwrap(); });
        m.zero_grad();
    }
}
