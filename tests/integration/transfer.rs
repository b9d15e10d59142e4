//! Checkpoint transfer: the pure helpers checked against hand-computed layouts and known SHA-256
//! vectors, then `upload` and `fetch` over real loopback TCP (multicast scouting off) against a
//! small reference store written here from the protocol's rules alone, which can misbehave on
//! cue: damage a chunk, drop a reply, refuse, or say start over.
//!
//! The coordinator's real store is tested with the same client in `coordinator::artifacts`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use integration::{free_port, random_bytes};
use protocol::transfer::{
    Assembler, Chunker, DEFAULT_CHUNK_BYTES, Layout, LayoutError, MAX_CHUNK_BYTES, Rejection,
    TransferError, TransferOptions, digest, fetch, upload,
};
use protocol::*;
use sha2::Digest as _;

/// SHA-256 straight from the sha2 crate: the reference the module's `digest` is checked against.
fn sha(bytes: &[u8]) -> Sha256 {
    Sha256(sha2::Sha256::digest(bytes).into())
}

// ---- pure helpers ----

#[test]
fn digest_matches_the_fips_180_vectors() {
    assert_eq!(
        digest(b"").hex(),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        digest(b"abc").hex(),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
}

#[test]
fn layouts_cut_every_chunk_full_but_the_last() {
    let layout = Layout::new(10, 4).unwrap();
    assert_eq!(layout, Layout { size: 10, chunk_bytes: 4, count: 3 });
    let ranges: Vec<_> = (0..4).map(|i| layout.range(i)).collect();
    assert_eq!(ranges, [Some(0..4), Some(4..8), Some(8..10), None]);
    // An exact multiple has no empty trailing chunk; an empty checkpoint is one empty chunk.
    assert_eq!(Layout::new(8, 4).unwrap().count, 2);
    assert_eq!(Layout::new(8, 4).unwrap().len(1), Some(4));
    let empty = Layout::new(0, 4).unwrap();
    assert_eq!((empty.count, empty.range(0)), (1, Some(0..0)));
    // 5 MiB at the default size: five full chunks.
    assert_eq!(Layout::new(5 << 20, DEFAULT_CHUNK_BYTES).unwrap().count, 5);

    assert_eq!(Layout::new(1, 0), Err(LayoutError::ChunkSize { chunk_bytes: 0 }));
    assert!(matches!(Layout::new(1, MAX_CHUNK_BYTES + 1), Err(LayoutError::ChunkSize { .. })));
    let too_many = u64::from(u32::MAX) + 1;
    assert_eq!(
        Layout::new(too_many, 1),
        Err(LayoutError::TooManyChunks { size: too_many, chunk_bytes: 1 })
    );
}

#[test]
fn a_layout_is_inferred_back_from_its_first_chunk_and_misfits_are_named() {
    for (size, chunk) in [(10u64, 4usize), (8, 4), (0, 4), (3, 4), (1 << 20, 1000)] {
        let layout = Layout::new(size, chunk).unwrap();
        let first = layout.len(0).unwrap();
        let inferred = Layout::infer(size, layout.count, first).unwrap();
        // Same chunk count and the same ranges (a single chunk's size is the whole).
        assert_eq!(inferred.count, layout.count, "{size}/{chunk}");
        for i in 0..layout.count {
            assert_eq!(inferred.range(i), layout.range(i), "{size}/{chunk} chunk {i}");
        }
    }
    let err = Layout::infer(10, 2, 4).unwrap_err();
    assert!(err.to_string().contains("2 chunks announced") && err.to_string().contains("make 3"));
    assert!(Layout::infer(10, 1, 9).unwrap_err().to_string().contains("single chunk of 9"));
    assert!(Layout::infer(10, 0, 4).is_err());
}

#[test]
fn the_chunker_covers_the_bytes_exactly_and_each_chunk_carries_its_digest() {
    let bytes = random_bytes(2_500_000, 1);
    let chunker = Chunker::new(&bytes, 42, 1 << 20).unwrap();
    let checkpoint = chunker.checkpoint();
    assert_eq!(checkpoint, CheckpointRef { hash: sha(&bytes), step: 42, size: 2_500_000 });
    let chunks: Vec<Chunk> = chunker.chunks().collect();
    assert_eq!(chunks.len(), 3);
    let lens: Vec<usize> = chunks.iter().map(|c| c.data.len()).collect();
    assert_eq!(lens, [1 << 20, 1 << 20, 2_500_000 - (2 << 20)]);
    let mut joined = Vec::new();
    for (i, chunk) in chunks.iter().enumerate() {
        assert_eq!((chunk.index, chunk.count, chunk.checkpoint), (i as u32, 3, checkpoint));
        assert_eq!(chunk.digest, sha(&chunk.data));
        joined.extend_from_slice(&chunk.data);
    }
    assert_eq!(joined, bytes);
    assert!(chunker.chunk(3).is_none());
}

#[test]
fn the_largest_chunk_fits_one_message_with_headroom() {
    let bytes = vec![0xa5; MAX_CHUNK_BYTES];
    let chunk = Chunker::new(&bytes, 1, MAX_CHUNK_BYTES).unwrap().chunk(0).unwrap();
    let attempt = Attempt { work: Id([7; 16]), number: u32::MAX };
    let encoded = encode(&Message::ChunkUpload(ChunkUpload { attempt, chunk }));
    assert!(encoded.len() < MAX_MESSAGE_BYTES / 2 + 1024, "{} bytes", encoded.len());
    assert!(matches!(decode(&encoded), Ok(Message::ChunkUpload(_))));
    // The default chunk leaves more than 3 MiB of room.
    const { assert!(DEFAULT_CHUNK_BYTES + (3 << 20) <= MAX_MESSAGE_BYTES) };
}

#[test]
fn the_assembler_rebuilds_the_bytes_and_rejects_what_does_not_fit() {
    let bytes = random_bytes(10_000, 2);
    let chunker = Chunker::new(&bytes, 5, 3000).unwrap();
    let chunks: Vec<Chunk> = chunker.chunks().collect();
    let mut assembler = Assembler::new(chunker.checkpoint());
    assert_eq!(assembler.next_index(), Some(0));
    assert!(matches!(assembler.accept(chunks[1].clone()), Err(Rejection::Inconsistent(_))));
    assembler.accept(chunks[0].clone()).unwrap();

    // A damaged chunk is rejected as such and leaves the assembly as it was.
    let mut damaged = chunks[1].clone();
    damaged.data[17] ^= 0x40;
    assert_eq!(assembler.accept(damaged), Err(Rejection::BadDigest));
    assert_eq!(assembler.next_index(), Some(1));
    // A chunk of another checkpoint, or one that changes the count.
    let mut other = chunks[1].clone();
    other.checkpoint.hash = Sha256([1; 32]);
    assert!(
        matches!(assembler.accept(other), Err(Rejection::Inconsistent(d)) if d.contains("0101"))
    );
    let mut recount = chunks[1].clone();
    recount.count = 5;
    assert!(matches!(assembler.accept(recount), Err(Rejection::Inconsistent(_))));

    for chunk in &chunks[1..] {
        assembler.accept(chunk.clone()).unwrap();
    }
    assert_eq!(assembler.next_index(), None);
    assert!(matches!(assembler.accept(chunks[3].clone()), Err(Rejection::Inconsistent(_))));
    assert_eq!(assembler.finish().unwrap(), bytes);
}

#[test]
fn the_assembler_checks_lengths_and_the_whole_hash() {
    let bytes = random_bytes(10_000, 3);
    let chunker = Chunker::new(&bytes, 5, 3000).unwrap();
    // A last chunk longer than the size allows, with a valid digest.
    let mut assembler = Assembler::new(chunker.checkpoint());
    for chunk in chunker.chunks().take(3) {
        assembler.accept(chunk).unwrap();
    }
    let mut long = chunker.chunk(3).unwrap();
    long.data.push(0);
    long.digest = sha(&long.data);
    assert!(
        matches!(assembler.accept(long), Err(Rejection::Inconsistent(d)) if d.contains("1001"))
    );
    assert!(matches!(
        Assembler::new(chunker.checkpoint()).finish(),
        Err(TransferError::Inconsistent { index: 0, .. })
    ));

    // Every chunk matches its digest, but the whole is not what the reference names.
    let claimed = CheckpointRef { hash: Sha256([0xcd; 32]), ..chunker.checkpoint() };
    let mut assembler = Assembler::new(claimed);
    for mut chunk in chunker.chunks() {
        chunk.checkpoint = claimed;
        assembler.accept(chunk).unwrap();
    }
    match assembler.finish() {
        Err(TransferError::HashMismatch { hash, actual, size }) => {
            assert_eq!((hash, actual, size), (claimed.hash, sha(&bytes), 10_000));
        }
        other => panic!("expected a hash mismatch, got {other:?}"),
    }
}

// ---- over the bus, against a reference store ----

/// What the reference store does to one request: `seen` counts the requests for this chunk
/// index so far, this one included.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Fault {
    None,
    /// Flip a byte of the chunk's data (upload: as received; fetch: after its digest).
    Flip,
    /// Drop the query without a reply.
    Drop,
    /// Claim the whole checkpoint did not verify.
    CorruptCheckpoint,
    /// Answer with the next chunk's index.
    WrongIndex,
}

type Script = Box<dyn Fn(Kind, u32, u32) -> Fault + Send + Sync>;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Kind {
    Upload,
    Fetch,
}

#[derive(Default)]
struct State {
    stored: HashMap<Sha256, Vec<u8>>,
    /// Per checkpoint: the digests and bytes of the chunks received in order.
    partial: HashMap<Sha256, (Vec<Sha256>, Vec<u8>)>,
    /// Every request as (kind, index), in arrival order.
    log: Vec<(Kind, u32)>,
}

/// Fetches are served in chunks of this size, unlike the uploads' 1 MiB: the client must follow
/// the store's layout.
const SERVE_CHUNK: usize = 768 << 10;

fn upload_answer(state: &mut State, upload: ChunkUpload, fault: Fault) -> Message {
    let Chunk { checkpoint, index, count, digest, mut data } = upload.chunk;
    let ack = |outcome| Message::ChunkAck(ChunkAck { hash: checkpoint.hash, index, outcome });
    if fault == Fault::Flip {
        data[0] ^= 1;
    }
    if sha(&data) != digest {
        return ack(ChunkOutcome::CorruptChunk);
    }
    if state.stored.contains_key(&checkpoint.hash) {
        return ack(ChunkOutcome::Complete);
    }
    let (digests, bytes) = state.partial.entry(checkpoint.hash).or_default();
    let next = digests.len() as u32;
    if index < next && digests[index as usize] == digest {
        return ack(ChunkOutcome::Stored);
    }
    if index != next {
        state.partial.remove(&checkpoint.hash);
        return ack(ChunkOutcome::CorruptCheckpoint);
    }
    digests.push(digest);
    bytes.extend_from_slice(&data);
    if digests.len() < count as usize {
        return ack(ChunkOutcome::Stored);
    }
    let (_, bytes) = state.partial.remove(&checkpoint.hash).unwrap();
    if fault == Fault::CorruptCheckpoint || sha(&bytes) != checkpoint.hash {
        return ack(ChunkOutcome::CorruptCheckpoint);
    }
    state.stored.insert(checkpoint.hash, bytes);
    ack(ChunkOutcome::Complete)
}

fn fetch_answer(state: &State, fetch: ChunkFetch, fault: Fault) -> Message {
    let Some(bytes) = state.stored.get(&fetch.hash) else {
        return Message::Refusal(Refusal {
            kind: RefusalKind::Unknown,
            text: format!("no checkpoint {} here", fetch.hash.hex()),
        });
    };
    let count = bytes.len().div_ceil(SERVE_CHUNK).max(1) as u32;
    let start = fetch.index as usize * SERVE_CHUNK;
    let mut data = bytes[start..(start + SERVE_CHUNK).min(bytes.len())].to_vec();
    let digest = sha(&data);
    if fault == Fault::Flip {
        data[0] ^= 1;
    }
    let index = if fault == Fault::WrongIndex { fetch.index + 1 } else { fetch.index };
    Message::Chunk(Chunk {
        checkpoint: CheckpointRef { hash: fetch.hash, step: 0, size: bytes.len() as u64 },
        index,
        count,
        digest,
        data,
    })
}

/// A reference store served on one session and a client session connected to it, once the
/// route is up.
async fn setup(script: Script) -> (Bus, Keys, Arc<Mutex<State>>, Bus) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port().unwrap());
    let server = Bus::open(&BusConfig { listen: vec![endpoint.clone()], ..BusConfig::default() })
        .await
        .unwrap();
    let client =
        Bus::open(&BusConfig { connect: vec![endpoint], ..BusConfig::default() }).await.unwrap();
    let keys = Keys::new("transfer-test").unwrap();
    let state = Arc::new(Mutex::new(State::default()));
    let mut uploads = server.serve(&keys.checkpoint_upload()).await.unwrap();
    let mut fetches = server.serve(&keys.checkpoint_fetch_any()).await.unwrap();
    let shared = Arc::clone(&state);
    tokio::spawn(async move {
        let mut seen: HashMap<(Kind, u32), u32> = HashMap::new();
        loop {
            let request = tokio::select! {
                Some(r) = uploads.next() => r,
                Some(r) = fetches.next() => r,
                else => break,
            };
            let (kind, index) = match &request.message {
                Message::ChunkUpload(u) => (Kind::Upload, u.chunk.index),
                Message::ChunkFetch(f) => (Kind::Fetch, f.index),
                _ => continue,
            };
            let n = seen.entry((kind, index)).or_default();
            *n += 1;
            let fault = script(kind, index, *n);
            let answer = {
                let mut state = shared.lock().unwrap();
                state.log.push((kind, index));
                if fault == Fault::Drop {
                    continue;
                }
                match request.message.clone() {
                    Message::ChunkUpload(u) => upload_answer(&mut state, u, fault),
                    Message::ChunkFetch(f) => fetch_answer(&state, f, fault),
                    _ => continue,
                }
            };
            request.reply(&answer).await.unwrap();
        }
    });
    // Wait for the route: a fetch of an unknown hash is refused once the store is reachable.
    let probe = Message::ChunkFetch(ChunkFetch { hash: Sha256([0; 32]), index: 0 });
    let start = Instant::now();
    let key = keys.checkpoint_fetch(&Sha256([0; 32]));
    while !matches!(
        client.query(&key, &probe, Duration::from_secs(1)).await,
        Err(BusError::Refused { .. })
    ) {
        assert!(start.elapsed() < Duration::from_secs(10), "store not reachable within 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    state.lock().unwrap().log.clear();
    (client, keys, state, server)
}

fn no_faults() -> Script {
    Box::new(|_, _, _| Fault::None)
}

fn opts() -> TransferOptions {
    TransferOptions {
        timeout: Duration::from_secs(5),
        backoff: Duration::from_millis(10),
        ..TransferOptions::default()
    }
}

const ATTEMPT: Attempt = Attempt { work: Id([9; 16]), number: 1 };

fn log(state: &Arc<Mutex<State>>, kind: Kind) -> Vec<u32> {
    state.lock().unwrap().log.iter().filter(|(k, _)| *k == kind).map(|(_, i)| *i).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn five_mib_go_up_in_five_chunks_and_come_back_byte_identical() {
    let (client, keys, state, _server) = setup(no_faults()).await;
    let bytes = random_bytes(5 << 20, 10);
    let checkpoint = upload(&client, &keys, ATTEMPT, 300, &bytes, &opts()).await.unwrap();
    assert_eq!(checkpoint, CheckpointRef { hash: sha(&bytes), step: 300, size: 5 << 20 });
    assert_eq!(log(&state, Kind::Upload), [0, 1, 2, 3, 4]);
    assert_eq!(state.lock().unwrap().stored[&checkpoint.hash], bytes);

    let fetched = fetch(&client, &keys, &checkpoint, &opts()).await.unwrap();
    assert!(fetched == bytes, "fetched bytes differ");
    // Served in the store's 768 KiB chunks: ceil(5 MiB / 768 KiB) = 7.
    assert_eq!(log(&state, Kind::Fetch), [0, 1, 2, 3, 4, 5, 6]);

    // Uploading what the store already holds ends at the first ack.
    let again = upload(&client, &keys, ATTEMPT, 300, &bytes, &opts()).await.unwrap();
    assert_eq!(again, checkpoint);
    assert_eq!(log(&state, Kind::Upload), [0, 1, 2, 3, 4, 0]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_chunk_damaged_on_the_way_up_and_a_lost_ack_are_both_resent() {
    let script: Script = Box::new(|kind, index, seen| match (kind, index, seen) {
        (Kind::Upload, 1, 1) => Fault::Flip,
        (Kind::Upload, 2, 1) => Fault::Drop,
        _ => Fault::None,
    });
    let (client, keys, state, _server) = setup(script).await;
    let bytes = random_bytes(3 << 20, 11);
    let checkpoint = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
    assert_eq!(log(&state, Kind::Upload), [0, 1, 1, 2, 2]);
    assert_eq!(state.lock().unwrap().stored[&checkpoint.hash], bytes);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_chunk_damaged_on_the_way_down_is_fetched_again() {
    let script: Script = Box::new(|kind, index, seen| match (kind, index, seen) {
        (Kind::Fetch, 1, 1) => Fault::Flip,
        (Kind::Fetch, 2, 1) => Fault::Drop,
        _ => Fault::None,
    });
    let (client, keys, state, _server) = setup(script).await;
    let bytes = random_bytes(2 << 20, 12);
    let checkpoint = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
    let fetched = fetch(&client, &keys, &checkpoint, &opts()).await.unwrap();
    assert!(fetched == bytes);
    assert_eq!(log(&state, Kind::Fetch), [0, 1, 1, 2, 2]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retries_and_restarts_are_bounded_and_the_errors_name_hash_and_chunk() {
    let script: Script = Box::new(|kind, index, _| match (kind, index) {
        (Kind::Upload, 1) => Fault::Flip,
        (Kind::Fetch, 0) => Fault::Flip,
        _ => Fault::None,
    });
    let (client, keys, state, _server) = setup(script).await;
    let bytes = random_bytes(1_500_000, 13);
    let hash = sha(&bytes);
    let opts = TransferOptions { retries: 2, ..opts() };
    let err = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts).await.unwrap_err();
    assert!(
        matches!(&err, TransferError::GaveUp { hash: h, index: 1, tries: 3, .. } if *h == hash),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(text.contains(&hash.hex()) && text.contains("chunk 1") && text.contains("damaged"));
    assert!(err.is_retryable());
    assert_eq!(log(&state, Kind::Upload), [0, 1, 1, 1]);

    // A fetch whose chunk 0 always arrives damaged.
    state.lock().unwrap().stored.insert(hash, bytes.clone());
    let checkpoint = CheckpointRef { hash, step: 1, size: bytes.len() as u64 };
    let err = fetch(&client, &keys, &checkpoint, &opts).await.unwrap_err();
    assert!(matches!(err, TransferError::GaveUp { index: 0, tries: 3, .. }), "{err:?}");
    assert!(err.to_string().contains("does not match its digest"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_the_store_cannot_verify_starts_over_a_bounded_number_of_times() {
    let script: Script = Box::new(|kind, index, _| match (kind, index) {
        (Kind::Upload, 1) => Fault::CorruptCheckpoint,
        _ => Fault::None,
    });
    let (client, keys, state, _server) = setup(script).await;
    let bytes = random_bytes(1_200_000, 14);
    let opts = TransferOptions { restarts: 2, ..opts() };
    let err = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts).await.unwrap_err();
    assert!(matches!(err, TransferError::CorruptCheckpoint { uploads: 3, index: 1, .. }), "{err}");
    assert_eq!(log(&state, Kind::Upload), [0, 1, 0, 1, 0, 1]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interrupted_upload_restarted_from_the_top_completes() {
    let (client, keys, state, _server) = setup(no_faults()).await;
    let bytes = random_bytes(4 << 20, 15);
    let chunker = Chunker::new(&bytes, 8, DEFAULT_CHUNK_BYTES).unwrap();
    // The first attempt sends two of its four chunks, then dies.
    for chunk in chunker.chunks().take(2) {
        let message = Message::ChunkUpload(ChunkUpload { attempt: ATTEMPT, chunk });
        let reply = client.query(&keys.checkpoint_upload(), &message, Duration::from_secs(5)).await;
        assert!(matches!(
            reply,
            Ok(Message::ChunkAck(ChunkAck { outcome: ChunkOutcome::Stored, .. }))
        ));
    }
    let second = Attempt { number: 2, ..ATTEMPT };
    let checkpoint = upload(&client, &keys, second, 8, &bytes, &opts()).await.unwrap();
    assert_eq!(checkpoint, chunker.checkpoint());
    assert_eq!(log(&state, Kind::Upload), [0, 1, 0, 1, 2, 3]);
    assert_eq!(state.lock().unwrap().stored[&checkpoint.hash], bytes);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_hashes_wrong_replies_and_a_bad_whole_are_clear_errors() {
    let script: Script = Box::new(|kind, index, _| match (kind, index) {
        (Kind::Fetch, 1) => Fault::WrongIndex,
        _ => Fault::None,
    });
    let (client, keys, _state, _server) = setup(script).await;
    let unknown = CheckpointRef { hash: Sha256([0xee; 32]), step: 1, size: 10 };
    let start = Instant::now();
    let err = fetch(&client, &keys, &unknown, &opts()).await.unwrap_err();
    assert!(start.elapsed() < Duration::from_secs(2), "a refusal must not be retried");
    match &err {
        TransferError::Refused { hash, index: 0, reason } => {
            assert_eq!(*hash, unknown.hash);
            assert_eq!(*reason, format!("no checkpoint {} here", unknown.hash.hex()));
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert!(!err.is_retryable());
    assert!(err.to_string().contains(&"ee".repeat(32)), "{err}");

    // The store answers chunk 1 with chunk 2.
    let bytes = random_bytes(2 << 20, 16);
    let checkpoint = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
    let err = fetch(&client, &keys, &checkpoint, &opts()).await.unwrap_err();
    assert!(
        matches!(&err, TransferError::Inconsistent { index: 1, detail, .. } if detail.contains("chunk 2")),
        "{err:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bytes_altered_in_the_store_fail_the_whole_hash() {
    let (client, keys, state, _server) = setup(no_faults()).await;
    let bytes = random_bytes(1 << 20, 17);
    let checkpoint = upload(&client, &keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
    state.lock().unwrap().stored.get_mut(&checkpoint.hash).unwrap()[800_000] ^= 1;
    let err = fetch(&client, &keys, &checkpoint, &opts()).await.unwrap_err();
    match &err {
        TransferError::HashMismatch { hash, size, .. } => {
            assert_eq!((*hash, *size), (checkpoint.hash, 1 << 20));
        }
        other => panic!("expected a hash mismatch, got {other:?}"),
    }
    assert!(err.to_string().contains(&checkpoint.hash.hex()), "{err}");
}
