//! Checkpoint transfer throughput over loopback Zenoh (two sessions, multicast off): upload and
//! fetch of a 32 MiB checkpoint through the artifact store, beside the bus's own query/reply
//! throughput carrying the same 32 MiB as 1 MiB payloads, measured in the same run. The ratio
//! is the cost of chunking, acks, hashing (client and store) and the store's disk writes.
//!
//! - `raw_up_1mib`: 32 queries each carrying a 1 MiB `Chunk`, answered `Ack` (what an upload
//!   would cost with nothing but the bus).
//! - `raw_down_1mib`: 32 `Ack` queries each answered by a 1 MiB `Chunk` (the same for a fetch).
//! - `upload_32mib`: `transfer::upload` into the store: per-chunk digests, whole hash on both
//!   sides, staging file, fsync and rename. Each iteration uploads new bytes (a stored
//!   checkpoint would be answered `Complete` at once); the store is pruned between iterations,
//!   outside the timing.
//! - `fetch_32mib`: `transfer::fetch` of a stored checkpoint (its whole hash checked once, then
//!   each chunk against its digest on both sides).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use coordinator::artifacts::{ArtifactStore, StoreConfig, serve};
use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use protocol::transfer::{self, TransferOptions};
use protocol::{Attempt, Bus, BusConfig, CheckpointRef, Chunk, Id, Keys, Message, Sha256};

const SIZE: usize = 32 << 20;
const PAYLOAD: usize = 1 << 20;

/// SplitMix64 bytes: incompressible, reproducible.
fn random_bytes(len: usize, seed: u64) -> Vec<u8> {
    let mut state = seed;
    let mut out = Vec::with_capacity(len + 8);
    while out.len() < len {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        out.extend_from_slice(&(z ^ (z >> 31)).to_le_bytes());
    }
    out.truncate(len);
    out
}

fn payload_chunk() -> Message {
    let data = random_bytes(PAYLOAD, 7);
    Message::Chunk(Chunk {
        checkpoint: CheckpointRef { hash: Sha256([0; 32]), step: 0, size: PAYLOAD as u64 },
        index: 0,
        count: 1,
        digest: transfer::digest(&data),
        data,
    })
}

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bench: bind a port");
    listener.local_addr().expect("bench: read the port").port()
}

struct Fixture {
    client: Bus,
    keys: Keys,
    raw: Keys,
    store: Arc<Mutex<ArtifactStore>>,
    /// The store's folder, removed when the fixture is dropped.
    _dir: tempfile::TempDir,
}

/// A server session running the artifact store and a raw echo of 1 MiB payloads (on the
/// `hello` key: up, on the `work` key: down), and a client session connected to it.
async fn fixture() -> Fixture {
    let dir = tempfile::Builder::new()
        .prefix("transfer-bench-")
        .tempdir()
        .expect("bench: make the store's folder");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let server = Bus::open(&BusConfig { listen: vec![endpoint.clone()], ..BusConfig::default() })
        .await
        .expect("bench: open the server session");
    let client = Bus::open(&BusConfig { connect: vec![endpoint], ..BusConfig::default() })
        .await
        .expect("bench: open the client session");
    let keys = Keys::new("bench").expect("bench: keys");
    let raw = Keys::new("bench-raw").expect("bench: keys");
    let store =
        ArtifactStore::open(dir.path(), StoreConfig::default()).expect("bench: open the store");
    let store = Arc::new(Mutex::new(store));
    let (server_keys, server_raw, server_store) = (keys.clone(), raw.clone(), Arc::clone(&store));
    tokio::spawn(async move {
        let mut up = server.serve(&server_raw.hello()).await.expect("bench: serve raw up");
        let mut down = server.serve(&server_raw.work()).await.expect("bench: serve raw down");
        let chunk = payload_chunk();
        let echo = async {
            loop {
                let (request, answer) = tokio::select! {
                    Some(r) = up.next() => (r, &Message::Ack),
                    Some(r) = down.next() => (r, &chunk),
                    else => break,
                };
                let _ = request.reply(answer).await;
            }
        };
        let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
        let store = serve(&server, &server_keys, server_store, |_| true, tx);
        let (served, ()) = tokio::join!(store, echo);
        served.expect("bench: serve the store");
    });
    // Wait for both routes.
    let start = Instant::now();
    loop {
        let second = Duration::from_secs(1);
        let raw_up = client.query(&raw.hello(), &Message::Ack, second).await.is_ok();
        let probe = protocol::ChunkFetch { hash: Sha256([0; 32]), index: 0 };
        let store_up = matches!(
            client
                .query(&keys.checkpoint_fetch(&probe.hash), &Message::ChunkFetch(probe), second)
                .await,
            Err(protocol::BusError::Refused { .. })
        );
        if raw_up && store_up {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(10), "bench: no route within 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Fixture { client, keys, raw, store, _dir: dir }
}

fn transfer_bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("bench: tokio runtime");
    let f = rt.block_on(fixture());
    let opts = TransferOptions::default();
    let attempt = Attempt { work: Id([1; 16]), number: 1 };
    let second = Duration::from_secs(5);

    let mut group = c.benchmark_group("transfer");
    group.sample_size(10).sampling_mode(SamplingMode::Flat);
    group.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    group.throughput(Throughput::Bytes(SIZE as u64));

    let up = payload_chunk();
    group.bench_function("raw_up_1mib", |b| {
        b.iter(|| {
            rt.block_on(async {
                for _ in 0..SIZE / PAYLOAD {
                    f.client.query(&f.raw.hello(), &up, second).await.expect("bench: raw up");
                }
            })
        })
    });
    group.bench_function("raw_down_1mib", |b| {
        b.iter(|| {
            rt.block_on(async {
                for _ in 0..SIZE / PAYLOAD {
                    f.client
                        .query(&f.raw.work(), &Message::Ack, second)
                        .await
                        .expect("bench: down");
                }
            })
        })
    });

    let mut bytes = random_bytes(SIZE, 11);
    let mut round = 0u64;
    group.bench_function("upload_32mib", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                round += 1;
                bytes[..8].copy_from_slice(&round.to_le_bytes());
                let start = Instant::now();
                rt.block_on(transfer::upload(&f.client, &f.keys, attempt, round, &bytes, &opts))
                    .expect("bench: upload");
                total += start.elapsed();
                let mut store = f.store.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                store.prune(&[]).expect("bench: prune");
            }
            total
        })
    });

    let checkpoint = f
        .store
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .insert(&bytes, 1)
        .expect("bench: insert");
    group.bench_function("fetch_32mib", |b| {
        b.iter(|| {
            let fetched = rt
                .block_on(transfer::fetch(&f.client, &f.keys, &checkpoint, &opts))
                .expect("bench: fetch");
            assert_eq!(fetched.len(), SIZE);
        })
    });
    group.finish();
}

criterion_group!(benches, transfer_bench);
criterion_main!(benches);
