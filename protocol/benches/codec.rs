//! Micro-benchmarks of the codec on a launch's largest message: a test phase's observations
//! for one agent, 5,000 lanes (10 runs × 500 starts), encoded into a kept buffer and decoded
//! with recycled lane arrays, as the processes do. End-to-end figures are `scq bench --ipc`.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

use protocol::{codec, Header, LaneObservation, Learn, Message, Observations, Spares};
use world::{Observation, Offset};

const LANES: usize = 5_000;

fn observations() -> Message {
    let lanes = (0..LANES)
        .map(|l| {
            let mut lo = LaneObservation::idle();
            lo.reward = -0.5;
            lo.learn = Learn::Nothing;
            lo.act = true;
            lo.obs = Observation::with_prey(0, 2, Offset { dx: (l % 9) as i16 - 4, dy: (l % 7) as i16 - 3 });
            lo.obs.others[1] = Offset { dx: (l % 5) as i16 - 2, dy: 1 };
            lo
        })
        .collect();
    Message::Observations(Observations {
        header: Header::new(7, 3, 11),
        to: 0,
        lane_ids: (0..LANES as u32).collect(),
        lanes,
        plan: None,
        max_plus_iterations: 0,
        last: false,
    })
}

fn observations_codec(c: &mut Criterion) {
    let msg = observations();
    // Encoded once here too, so that the decoding benchmark also runs on its own (`-- decode`).
    let mut bytes = codec::encode(&msg, "bench").expect("encodes");
    c.bench_function("encode 5,000 lanes of observations", |b| {
        b.iter(|| {
            bytes.clear();
            codec::encode_append(black_box(&msg), &mut bytes, "bench").expect("encodes");
            black_box(bytes.len())
        })
    });
    let mut spares = Spares::default();
    c.bench_function("decode 5,000 lanes of observations", |b| {
        b.iter(|| {
            let m: Message = protocol::wire::with_spares(&mut spares, || codec::decode(black_box(&bytes), "bench"))
                .expect("decodes");
            m.recycle(&mut spares);
        })
    });
}

criterion_group!(benches, observations_codec);
criterion_main!(benches);
