//! Checkpoint transfer, client side: what trainer and evaluator peers use to move a checkpoint
//! to and from the coordinator's artifact store.
//!
//! A checkpoint never travels as one Zenoh message (large messages stall a link): it is cut into
//! chunks of [`DEFAULT_CHUNK_BYTES`], well under [`MAX_MESSAGE_BYTES`], each carrying its own
//! SHA-256 so a damaged chunk is caught and sent again on its own. Every chunk is a query with a
//! reply ([`Bus::query`]), because puts may be dropped under congestion.
//!
//! - [`upload`] sends chunk after chunk on `ckpt/upload` and follows each [`ChunkAck`](crate::message::ChunkAck): next
//!   chunk, resend, start over, or done.
//! - [`fetch`] asks `ckpt/fetch/<hex>` for chunk after chunk and assembles them, checking each
//!   chunk's digest and the whole SHA-256.
//! - The pure parts, [`Layout`], [`Chunker`], [`Assembler`] and [`digest`], hold no I/O and are
//!   shared with the store side.
//!
//! What this module is not: the store. Where checkpoints live and which are kept is the
//! coordinator's business.

use std::ops::Range;
use std::time::Duration;

use sha2::Digest as _;

use crate::bus::{Bus, BusError};
use crate::codec::MAX_MESSAGE_BYTES;
use crate::keys::Keys;
use crate::message::{
    Attempt, CheckpointRef, Chunk, ChunkFetch, ChunkOutcome, ChunkUpload, Message, Sha256,
};

/// The chunk size peers use unless told otherwise.
pub const DEFAULT_CHUNK_BYTES: usize = 1 << 20;

/// The largest chunk allowed: half of [`MAX_MESSAGE_BYTES`], so a chunk, its envelope and its
/// other fields always fit in one message with room to spare.
pub const MAX_CHUNK_BYTES: usize = MAX_MESSAGE_BYTES / 2;

const _: () = assert!(DEFAULT_CHUNK_BYTES <= MAX_CHUNK_BYTES);

/// The SHA-256 of `bytes`.
pub fn digest(bytes: &[u8]) -> Sha256 {
    Sha256(sha2::Sha256::digest(bytes).into())
}

/// A chunk layout that cannot be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LayoutError {
    /// The chunk size is 0 or above [`MAX_CHUNK_BYTES`].
    #[error("chunk size {chunk_bytes} bytes is outside 1..={MAX_CHUNK_BYTES}")]
    ChunkSize {
        /// The rejected size.
        chunk_bytes: u64,
    },
    /// More chunks than a `u32` index can name.
    #[error("{size} bytes in chunks of {chunk_bytes} bytes need more than {} chunks", u32::MAX)]
    TooManyChunks {
        /// The checkpoint size.
        size: u64,
        /// The chunk size.
        chunk_bytes: u64,
    },
    /// A chunk's count or length does not fit the checkpoint's size.
    #[error("{detail}")]
    Mismatch {
        /// What does not fit.
        detail: String,
    },
}

/// How a checkpoint of `size` bytes is cut: every chunk holds `chunk_bytes` bytes except the last,
/// which holds the rest (1 to `chunk_bytes` bytes). An empty checkpoint is one empty chunk, so
/// every checkpoint has at least one chunk to carry its reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// The checkpoint's size in bytes.
    pub size: u64,
    /// Bytes per chunk (all but the last).
    pub chunk_bytes: u64,
    /// Number of chunks, at least 1.
    pub count: u32,
}

impl Layout {
    /// The layout of `size` bytes in chunks of `chunk_bytes`.
    pub fn new(size: u64, chunk_bytes: usize) -> Result<Layout, LayoutError> {
        let chunk_bytes = chunk_bytes as u64;
        if chunk_bytes == 0 || chunk_bytes > MAX_CHUNK_BYTES as u64 {
            return Err(LayoutError::ChunkSize { chunk_bytes });
        }
        let count = size.div_ceil(chunk_bytes).max(1);
        let count =
            u32::try_from(count).map_err(|_| LayoutError::TooManyChunks { size, chunk_bytes })?;
        Ok(Layout { size, chunk_bytes, count })
    }

    /// The layout a sender used, from the checkpoint size, the chunk count it announced and the
    /// length of its chunk 0 (the chunk size, unless there is only one chunk).
    pub fn infer(size: u64, count: u32, first_len: usize) -> Result<Layout, LayoutError> {
        let mismatch = |detail: String| Err(LayoutError::Mismatch { detail });
        if count == 0 {
            return mismatch("a chunk count of 0".to_string());
        }
        if count == 1 && first_len as u64 != size {
            return mismatch(format!(
                "a single chunk of {first_len} bytes for a checkpoint of {size} bytes"
            ));
        }
        let chunk_bytes = if count == 1 { (size as usize).max(1) } else { first_len };
        let layout = Layout::new(size, chunk_bytes)?;
        if layout.count != count {
            return mismatch(format!(
                "{count} chunks announced, but {size} bytes in chunks of {chunk_bytes} bytes make {}",
                layout.count
            ));
        }
        Ok(layout)
    }

    /// The byte range of chunk `index`, or `None` past the last chunk.
    pub fn range(&self, index: u32) -> Option<Range<u64>> {
        if index >= self.count {
            return None;
        }
        let start = u64::from(index) * self.chunk_bytes;
        Some(start..(start + self.chunk_bytes).min(self.size))
    }

    /// The length of chunk `index`, or `None` past the last chunk.
    pub fn len(&self, index: u32) -> Option<usize> {
        self.range(index).map(|r| (r.end - r.start) as usize)
    }
}

/// Cuts one checkpoint into [`Chunk`]s on demand, so an upload never holds a second copy of it.
pub struct Chunker<'a> {
    bytes: &'a [u8],
    checkpoint: CheckpointRef,
    layout: Layout,
}

impl<'a> Chunker<'a> {
    /// Hashes `bytes` (the checkpoint taken after `step`) and plans chunks of `chunk_bytes`.
    pub fn new(bytes: &'a [u8], step: u64, chunk_bytes: usize) -> Result<Chunker<'a>, LayoutError> {
        let layout = Layout::new(bytes.len() as u64, chunk_bytes)?;
        let checkpoint = CheckpointRef { hash: digest(bytes), step, size: bytes.len() as u64 };
        Ok(Chunker { bytes, checkpoint, layout })
    }

    /// The checkpoint's reference.
    pub fn checkpoint(&self) -> CheckpointRef {
        self.checkpoint
    }

    /// Its layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Chunk `index` with its digest, or `None` past the last chunk.
    pub fn chunk(&self, index: u32) -> Option<Chunk> {
        let range = self.layout.range(index)?;
        let data = self.bytes[range.start as usize..range.end as usize].to_vec();
        Some(Chunk {
            checkpoint: self.checkpoint,
            index,
            count: self.layout.count,
            digest: digest(&data),
            data,
        })
    }

    /// Every chunk, in order.
    pub fn chunks(&self) -> impl Iterator<Item = Chunk> + '_ {
        (0..self.layout.count).filter_map(|index| self.chunk(index))
    }
}

/// Why [`Assembler::accept`] turned a chunk down.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rejection {
    /// The bytes do not match the chunk's digest: damaged on the way, ask again.
    BadDigest,
    /// The chunk is not the one asked for or does not fit the checkpoint; asking again will not
    /// help.
    Inconsistent(String),
}

/// The largest buffer reserved up front; beyond it the buffer grows as chunks arrive, so a
/// reference claiming an absurd size cannot make us allocate before any data came.
const MAX_RESERVE: u64 = 64 << 20;

/// Puts a checkpoint back together from its chunks, taken in order, checking each chunk and
/// the whole against `expected`.
pub struct Assembler {
    expected: CheckpointRef,
    layout: Option<Layout>,
    next: u32,
    data: Vec<u8>,
    hasher: sha2::Sha256,
}

impl Assembler {
    /// An empty assembly of the checkpoint `expected`.
    pub fn new(expected: CheckpointRef) -> Assembler {
        Assembler {
            expected,
            layout: None,
            next: 0,
            data: Vec::with_capacity(expected.size.min(MAX_RESERVE) as usize),
            hasher: sha2::Sha256::new(),
        }
    }

    /// The index of the chunk wanted next, or `None` once every chunk is in.
    pub fn next_index(&self) -> Option<u32> {
        match self.layout {
            Some(layout) if self.next >= layout.count => None,
            _ => Some(self.next),
        }
    }

    /// Takes chunk [`Assembler::next_index`].
    pub fn accept(&mut self, chunk: Chunk) -> Result<(), Rejection> {
        let inconsistent = |detail: String| Err(Rejection::Inconsistent(detail));
        let Some(index) = self.next_index() else {
            return inconsistent(format!("chunk {} arrived after the last chunk", chunk.index));
        };
        if chunk.checkpoint.hash != self.expected.hash {
            return inconsistent(format!(
                "reply is for checkpoint {}",
                chunk.checkpoint.hash.hex()
            ));
        }
        if chunk.checkpoint.size != self.expected.size {
            return inconsistent(format!(
                "reply says the checkpoint has {} bytes, expected {}",
                chunk.checkpoint.size, self.expected.size
            ));
        }
        if chunk.index != index {
            return inconsistent(format!("reply carries chunk {}", chunk.index));
        }
        if digest(&chunk.data) != chunk.digest {
            return Err(Rejection::BadDigest);
        }
        let layout = match self.layout {
            Some(layout) => layout,
            None => Layout::infer(self.expected.size, chunk.count, chunk.data.len())
                .map_err(|e| Rejection::Inconsistent(e.to_string()))?,
        };
        if chunk.count != layout.count {
            return inconsistent(format!(
                "reply says {} chunks, chunk 0 said {}",
                chunk.count, layout.count
            ));
        }
        if Some(chunk.data.len()) != layout.len(index) {
            return inconsistent(format!(
                "chunk holds {} bytes, the layout wants {}",
                chunk.data.len(),
                layout.len(index).unwrap_or(0)
            ));
        }
        self.layout = Some(layout);
        self.hasher.update(&chunk.data);
        self.data.extend_from_slice(&chunk.data);
        self.next += 1;
        Ok(())
    }

    /// The checkpoint's bytes, once every chunk is in and the whole matches its SHA-256.
    pub fn finish(self) -> Result<Vec<u8>, TransferError> {
        let hash = self.expected.hash;
        if let Some(index) = self.next_index() {
            return Err(TransferError::Inconsistent {
                hash,
                index,
                detail: "assembly finished before its last chunk".to_string(),
            });
        }
        let actual = Sha256(self.hasher.finalize().into());
        if actual != hash {
            return Err(TransferError::HashMismatch { hash, actual, size: self.data.len() as u64 });
        }
        Ok(self.data)
    }
}

/// How transfers behave.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TransferOptions {
    /// Chunk size of uploads (1..=[`MAX_CHUNK_BYTES`]); fetches use the store's.
    pub chunk_bytes: usize,
    /// How long to wait for each chunk's reply.
    pub timeout: Duration,
    /// How many times one chunk is sent again (timeout, transport fault, damaged chunk) before
    /// the transfer gives up.
    pub retries: u32,
    /// How many times an upload starts over when the store cannot continue it.
    pub restarts: u32,
    /// Pause before a retry after a timeout or transport fault, times the retry's number.
    pub backoff: Duration,
}

impl Default for TransferOptions {
    fn default() -> Self {
        TransferOptions {
            chunk_bytes: DEFAULT_CHUNK_BYTES,
            timeout: Duration::from_secs(10),
            retries: 4,
            restarts: 2,
            backoff: Duration::from_millis(100),
        }
    }
}

/// Why a transfer failed. Every variant names the checkpoint by its full hex hash (the name of
/// its file in the store) and, where one is at fault, the chunk.
#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    /// The options or the checkpoint's size give no valid chunk layout.
    #[error("cannot cut the checkpoint into chunks: {0}")]
    Layout(#[from] LayoutError),
    /// The store turned a chunk down: unknown checkpoint, stale attempt, corrupt store file.
    #[error("checkpoint {}: chunk {index} refused by the store: {reason}", .hash.hex())]
    Refused {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// The store's reason.
        reason: String,
    },
    /// A chunk failed every try: timeouts, transport faults or damage on the way.
    #[error("checkpoint {}: chunk {index} failed {tries} tries, last: {cause}", .hash.hex())]
    GaveUp {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// Tries made.
        tries: u32,
        /// What went wrong the last time.
        cause: String,
    },
    /// The store could not complete the upload however often it started over.
    #[error(
        "checkpoint {}: upload started {uploads} times, the store could not complete it (last at chunk {index}: whole checkpoint corrupt or upload state lost)",
        .hash.hex()
    )]
    CorruptCheckpoint {
        /// The checkpoint.
        hash: Sha256,
        /// How many times the upload started.
        uploads: u32,
        /// The chunk whose ack said start over.
        index: u32,
    },
    /// Every chunk was stored, yet the store never said the checkpoint is complete.
    #[error("checkpoint {}: all {count} chunks stored but never reported complete", .hash.hex())]
    NotCompleted {
        /// The checkpoint.
        hash: Sha256,
        /// Its chunk count.
        count: u32,
    },
    /// The reply was another kind of message than the protocol says.
    #[error("checkpoint {}: chunk {index}: unexpected {kind} reply", .hash.hex())]
    Unexpected {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// The reply's kind.
        kind: &'static str,
    },
    /// A reply does not fit the transfer (wrong checkpoint, chunk, count or length).
    #[error("checkpoint {}: chunk {index}: {detail}", .hash.hex())]
    Inconsistent {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// What does not fit.
        detail: String,
    },
    /// The bus failed in a way a retry cannot mend (e.g. an undecodable reply).
    #[error("checkpoint {}: chunk {index}: {source}", .hash.hex())]
    Bus {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// The bus error.
        #[source]
        source: BusError,
    },
    /// Every chunk matched its digest but the whole did not match the checkpoint's hash.
    #[error("checkpoint {}: the {size} bytes fetched hash to {}", .hash.hex(), .actual.hex())]
    HashMismatch {
        /// The checkpoint.
        hash: Sha256,
        /// What the bytes hash to.
        actual: Sha256,
        /// How many bytes.
        size: u64,
    },
}

impl TransferError {
    /// Whether running the same transfer again later may succeed (the network or the store was
    /// unwell), as opposed to a refusal or a reply that cannot fit.
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            TransferError::GaveUp { .. }
                | TransferError::CorruptCheckpoint { .. }
                | TransferError::HashMismatch { .. }
        )
    }
}

/// The retry budget of one chunk.
struct Retries<'a> {
    hash: Sha256,
    index: u32,
    opts: &'a TransferOptions,
    failures: u32,
}

impl<'a> Retries<'a> {
    fn new(hash: Sha256, index: u32, opts: &'a TransferOptions) -> Retries<'a> {
        Retries { hash, index, opts, failures: 0 }
    }

    /// Counts a failed try; gives up past the budget, otherwise pauses before the next try.
    async fn again(&mut self, cause: String) -> Result<(), TransferError> {
        self.failures += 1;
        let (hash, index, tries) = (self.hash, self.index, self.failures);
        if tries > self.opts.retries {
            return Err(TransferError::GaveUp { hash, index, tries, cause });
        }
        tracing::debug!(hash = %hash.hex(), index, tries, %cause, "retrying chunk");
        tokio::time::sleep(self.opts.backoff * tries).await;
        Ok(())
    }
}

/// Sorts a bus error: a timeout or transport fault is a cause to retry, a refusal or anything
/// else ends the transfer.
fn bus_failure(hash: Sha256, index: u32, error: BusError) -> Result<String, TransferError> {
    match error {
        BusError::Refused { reason, .. } => Err(TransferError::Refused { hash, index, reason }),
        error if error.is_retryable() => Ok(error.to_string()),
        source => Err(TransferError::Bus { hash, index, source }),
    }
}

/// Uploads `bytes`, the checkpoint `attempt` took after `step`, to the artifact store, and
/// returns its reference once the store has verified and stored the whole.
///
/// Chunks go one at a time, each a query on `ckpt/upload` answered by a [`ChunkAck`](crate::message::ChunkAck). A chunk the
/// store found damaged, or whose reply did not come, is sent again (at most `opts.retries`
/// times); when the store cannot continue (the whole did not verify, or it lost the upload) the
/// upload starts over from chunk 0 (at most `opts.restarts` times). The store may answer
/// `Complete` early when it holds the checkpoint already.
pub async fn upload(
    bus: &Bus,
    keys: &Keys,
    attempt: Attempt,
    step: u64,
    bytes: &[u8],
    opts: &TransferOptions,
) -> Result<CheckpointRef, TransferError> {
    let chunker = Chunker::new(bytes, step, opts.chunk_bytes)?;
    let checkpoint = chunker.checkpoint();
    let hash = checkpoint.hash;
    let count = chunker.layout().count;
    let key = keys.checkpoint_upload();
    let mut uploads = 0;
    'upload: loop {
        uploads += 1;
        for index in 0..count {
            let Some(chunk) = chunker.chunk(index) else { break };
            let message = Message::ChunkUpload(ChunkUpload { attempt, chunk });
            let mut retries = Retries::new(hash, index, opts);
            let outcome = loop {
                let cause = match bus.query(&key, &message, opts.timeout).await {
                    Ok(Message::ChunkAck(ack)) if ack.hash == hash && ack.index == index => {
                        match ack.outcome {
                            ChunkOutcome::CorruptChunk => {
                                "the store found the chunk damaged".to_string()
                            }
                            outcome => break outcome,
                        }
                    }
                    Ok(Message::ChunkAck(ack)) => {
                        return Err(TransferError::Inconsistent {
                            hash,
                            index,
                            detail: format!(
                                "ack is for chunk {} of checkpoint {}",
                                ack.index,
                                ack.hash.hex()
                            ),
                        });
                    }
                    Ok(other) => {
                        return Err(TransferError::Unexpected { hash, index, kind: other.kind() });
                    }
                    Err(error) => bus_failure(hash, index, error)?,
                };
                retries.again(cause).await?;
            };
            match outcome {
                ChunkOutcome::Complete => return Ok(checkpoint),
                ChunkOutcome::CorruptCheckpoint => {
                    if uploads > opts.restarts {
                        return Err(TransferError::CorruptCheckpoint { hash, uploads, index });
                    }
                    tracing::warn!(hash = %hash.hex(), index, "the store asked to start over");
                    continue 'upload;
                }
                ChunkOutcome::Stored | ChunkOutcome::CorruptChunk => {}
            }
        }
        return Err(TransferError::NotCompleted { hash, count });
    }
}

/// Fetches the checkpoint `checkpoint` from the artifact store, chunk by chunk from
/// `ckpt/fetch/<hex>`, and returns its bytes once each chunk matched its digest and the whole
/// matched its SHA-256. A damaged chunk or a missing reply is asked for again (at most
/// `opts.retries` times); a refusal (e.g. an unknown hash) ends the fetch at once.
pub async fn fetch(
    bus: &Bus,
    keys: &Keys,
    checkpoint: &CheckpointRef,
    opts: &TransferOptions,
) -> Result<Vec<u8>, TransferError> {
    let hash = checkpoint.hash;
    let key = keys.checkpoint_fetch(&hash);
    let mut assembler = Assembler::new(*checkpoint);
    while let Some(index) = assembler.next_index() {
        let request = Message::ChunkFetch(ChunkFetch { hash, index });
        let mut retries = Retries::new(hash, index, opts);
        loop {
            let cause = match bus.query(&key, &request, opts.timeout).await {
                Ok(Message::Chunk(chunk)) => match assembler.accept(chunk) {
                    Ok(()) => break,
                    Err(Rejection::BadDigest) => "the chunk does not match its digest".to_string(),
                    Err(Rejection::Inconsistent(detail)) => {
                        return Err(TransferError::Inconsistent { hash, index, detail });
                    }
                },
                Ok(other) => {
                    return Err(TransferError::Unexpected { hash, index, kind: other.kind() });
                }
                Err(error) => bus_failure(hash, index, error)?,
            };
            retries.again(cause).await?;
        }
    }
    assembler.finish()
}
