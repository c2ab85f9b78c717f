//! Put throughput of gradient-sized messages between two zenoh peers over TCP loopback, with
//! congestion control Block (as learner and actors use), counted when they are received.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rally_bus::zenoh::Wait;
use rally_bus::{put_reliable, BusConfig, Keys};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn put_throughput(c: &mut Criterion) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let receiver = BusConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    }
    .open()
    .expect("the receiving session");
    let sender = BusConfig {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    }
    .open()
    .expect("the sending session");
    let keys = Keys::new("bench").expect("a run name");
    let received = Arc::new(AtomicU64::new(0));
    let counter = received.clone();
    let _sub = receiver
        .declare_subscriber(keys.all_grads())
        .callback(move |sample| {
            // Touch the payload as a consumer would.
            std::hint::black_box(sample.payload().len());
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .expect("a subscriber");
    let key = keys.grads("bench", 0);
    // Wait until the subscription has reached the sender.
    let deadline = Instant::now() + Duration::from_secs(10);
    while received.load(Ordering::Relaxed) == 0 {
        put_reliable(&sender, &key, vec![0; 16]).expect("a put");
        std::thread::sleep(Duration::from_millis(20));
        assert!(
            Instant::now() < deadline,
            "the subscription never reached the sender"
        );
    }

    let mut group = c.benchmark_group("put_block_loopback");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    // From a small network's bf16 gradients up to a 1.2 M-parameter network's f32 ones.
    for size in [256 << 10, 1 << 20, 2_500_000, 5_000_000] {
        let payload = vec![1u8; size];
        group.throughput(Throughput::Bytes(size as u64));
        group.bench_with_input(BenchmarkId::from_parameter(size), &payload, |b, payload| {
            b.iter_custom(|iters| {
                let start_count = received.load(Ordering::Relaxed);
                let start = Instant::now();
                for _ in 0..iters {
                    put_reliable(&sender, &key, payload.clone()).expect("a put");
                }
                while received.load(Ordering::Relaxed) < start_count + iters {
                    std::hint::spin_loop();
                }
                start.elapsed()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, put_throughput);
criterion_main!(benches);
