//! The coordinator's artifact store: checkpoints on disk, addressed by their SHA-256, and the
//! handlers that receive uploads and serve fetches over the bus.
//!
//! On disk, under `<run dir>/artifacts/`:
//! - `<64 hex digits>`: the checkpoint whose SHA-256 is that name. A file gets its real name only
//!   by a rename, after its whole hash was verified and its bytes synced, so a crash never leaves
//!   a half file under a real name.
//! - `staging/<hex>.part`: an upload in progress (at most [`StoreConfig::max_staged`] of them).
//!   Staging files do not survive a restart; their senders are told to start over.
//!
//! Names are made from [`Sha256`] values only: no path that arrives on the wire is ever used, and
//! nothing outside the store's directory is read or written. A file whose bytes no longer match
//! its name is reported as [`ArtifactError::Corrupt`] and removed.
//!
//! The handlers ([`ArtifactStore::on_upload`], [`ArtifactStore::on_fetch`]) are plain functions
//! of the store; [`serve`] answers both key expressions with them. Which checkpoints to keep is
//! the caller's decision ([`retained`], then [`ArtifactStore::prune`]).
//!
//! What this module is not: the client side (that is `protocol::transfer`) or the record of
//! which run owns which checkpoint (the scheduler keeps it, told by [`StoredCheckpoint`]s).

use std::collections::{BTreeSet, HashMap, HashSet};
use std::fs::{self, File};
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use protocol::transfer::{self, Layout, LayoutError};
use protocol::{
    Attempt, Bus, BusError, CheckpointRef, Chunk, ChunkAck, ChunkFetch, ChunkOutcome, ChunkUpload,
    Id, Keys, Message, Refusal, RefusalKind, Sha256,
};
use sha2::Digest as _;
use tokio::sync::mpsc;

/// The store's folder inside a run directory.
pub const DIR_NAME: &str = "artifacts";

/// The staging folder inside the store's folder.
const STAGING: &str = "staging";

/// How the store behaves.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StoreConfig {
    /// Chunk size of served fetches (1..=`protocol::transfer::MAX_CHUNK_BYTES`).
    pub chunk_bytes: usize,
    /// Uploads claiming more bytes than this are refused.
    pub max_checkpoint_bytes: u64,
    /// Uploads staged at once; past it the least recently touched one is dropped (its sender
    /// is told to start over).
    pub max_staged: usize,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            chunk_bytes: transfer::DEFAULT_CHUNK_BYTES,
            max_checkpoint_bytes: 16 << 30,
            max_staged: 8,
        }
    }
}

/// What went wrong in the store.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    /// The store's configuration is unusable.
    #[error("artifact store configuration: {detail}")]
    Config {
        /// What is wrong.
        detail: String,
    },
    /// A file operation failed.
    #[error("artifact store: cannot {action} {}: {source}", .path.display())]
    Io {
        /// `create`, `read`, `write`, `rename`, …
        action: &'static str,
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// No such checkpoint in the store.
    #[error("no checkpoint {} in the artifact store", .hash.hex())]
    Unknown {
        /// The hash asked for.
        hash: Sha256,
    },
    /// The file no longer matches its name; it was removed.
    #[error("checkpoint {} in the artifact store is corrupt ({detail}); the file was removed", .hash.hex())]
    Corrupt {
        /// The checkpoint.
        hash: Sha256,
        /// What did not match.
        detail: String,
    },
    /// A fetch asked for a chunk past the last.
    #[error("checkpoint {}: there is no chunk {index}, it has {count}", .hash.hex())]
    OutOfRange {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk asked for.
        index: u32,
        /// Its chunk count.
        count: u32,
    },
    /// An uploaded chunk that cannot be part of its checkpoint.
    #[error("checkpoint {}: invalid chunk {index}: {detail}", .hash.hex())]
    InvalidChunk {
        /// The checkpoint.
        hash: Sha256,
        /// The chunk.
        index: u32,
        /// Why.
        detail: String,
    },
    /// An upload above [`StoreConfig::max_checkpoint_bytes`].
    #[error("checkpoint {} of {size} bytes exceeds the store's limit of {limit} bytes", .hash.hex())]
    TooLarge {
        /// The checkpoint.
        hash: Sha256,
        /// Its claimed size.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A stored file too large to serve in chunks of the configured size.
    #[error("checkpoint {}: {source}", .hash.hex())]
    Layout {
        /// The checkpoint.
        hash: Sha256,
        /// Why.
        #[source]
        source: LayoutError,
    },
    /// A handler task died.
    #[error("artifact store handler failed: {detail}")]
    Internal {
        /// What happened.
        detail: String,
    },
    /// The bus could not serve the store's keys.
    #[error(transparent)]
    Bus(#[from] BusError),
}

impl ArtifactError {
    /// The refusal a peer gets for this error.
    pub fn refusal(&self) -> Refusal {
        let kind = match self {
            ArtifactError::Unknown { .. } | ArtifactError::Corrupt { .. } => RefusalKind::Unknown,
            _ => RefusalKind::Invalid,
        };
        Refusal { kind, text: self.to_string() }
    }
}

fn io_error(action: &'static str, path: &Path) -> impl FnOnce(io::Error) -> ArtifactError {
    let path = path.to_path_buf();
    move |source| ArtifactError::Io { action, path, source }
}

/// The answer to one uploaded chunk.
#[derive(Clone, Debug, PartialEq)]
pub struct UploadOutcome {
    /// What the uploader is told.
    pub ack: ChunkAck,
    /// The checkpoint, when this chunk completed it (or it was already held): the scheduler
    /// learns from this which attempt stored which checkpoint.
    pub stored: Option<CheckpointRef>,
}

/// An upload in progress: chunks `0..digests.len()` are in `file`.
struct Staged {
    checkpoint: CheckpointRef,
    layout: Layout,
    digests: Vec<Sha256>,
    hasher: sha2::Sha256,
    file: File,
    path: PathBuf,
    touched: u64,
}

/// A stored file whose whole hash was checked, with the digest of each served chunk, so every
/// later chunk read is checked without hashing the whole file again.
struct Verified {
    layout: Layout,
    digests: Vec<Sha256>,
}

/// Where an uploaded chunk stands against the upload staged for its checkpoint.
enum Position {
    /// No upload staged.
    Fresh,
    /// The staged upload has another layout or other bytes at this index.
    Conflict,
    /// Already staged with the same bytes (a resend or a restarted sender).
    Have,
    /// The chunk the staged upload needs next.
    Next,
    /// Beyond the next one: a chunk was lost.
    Ahead,
}

/// The content-addressed checkpoint store of one run directory.
pub struct ArtifactStore {
    dir: PathBuf,
    staging: PathBuf,
    config: StoreConfig,
    uploads: HashMap<Sha256, Staged>,
    verified: HashMap<Sha256, Verified>,
    /// Steps learned from uploads, for the references served with chunks (0 when unknown).
    steps: HashMap<Sha256, u64>,
    /// Counts store operations, to find the least recently touched upload.
    clock: u64,
}

/// `<hex>` for a stored checkpoint name, exactly as [`Sha256::hex`] writes it.
fn parse_name(name: &str) -> Option<Sha256> {
    Sha256::from_hex(name).filter(|hash| hash.hex() == name)
}

impl ArtifactStore {
    /// Opens (creating) the store under `<run_dir>/artifacts/` and clears staging files left by
    /// an earlier process.
    pub fn open(run_dir: &Path, config: StoreConfig) -> Result<ArtifactStore, ArtifactError> {
        Layout::new(0, config.chunk_bytes)
            .map_err(|e| ArtifactError::Config { detail: format!("chunk_bytes: {e}") })?;
        if config.max_staged == 0 {
            return Err(ArtifactError::Config { detail: "max_staged must be at least 1".into() });
        }
        let dir = run_dir.join(DIR_NAME);
        let staging = dir.join(STAGING);
        fs::create_dir_all(&staging).map_err(io_error("create", &staging))?;
        // Uploads in progress died with the process that took them; their senders start over.
        for entry in fs::read_dir(&staging).map_err(io_error("list", &staging))? {
            let entry = entry.map_err(io_error("list", &staging))?;
            let name = entry.file_name();
            let ours = name.to_str().and_then(|n| n.split_once('.')).is_some_and(|(stem, ext)| {
                parse_name(stem).is_some() && matches!(ext, "part" | "insert")
            });
            if ours {
                let path = entry.path();
                fs::remove_file(&path).map_err(io_error("remove", &path))?;
            }
        }
        Ok(ArtifactStore {
            dir,
            staging,
            config,
            uploads: HashMap::new(),
            verified: HashMap::new(),
            steps: HashMap::new(),
            clock: 0,
        })
    }

    /// The store's folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The path of checkpoint `hash`, whether or not it is stored.
    pub fn path(&self, hash: &Sha256) -> PathBuf {
        self.dir.join(hash.hex())
    }

    fn staging_path(&self, hash: &Sha256, ext: &str) -> PathBuf {
        self.staging.join(format!("{}.{ext}", hash.hex()))
    }

    /// Whether a file for `hash` is stored (not whether it is intact).
    pub fn contains(&self, hash: &Sha256) -> bool {
        self.path(hash).is_file()
    }

    /// Uploads in progress.
    pub fn staged(&self) -> usize {
        self.uploads.len()
    }

    /// The stored checkpoints and their sizes, by hash. Files not named by a hash are ignored.
    pub fn list(&self) -> Result<Vec<(Sha256, u64)>, ArtifactError> {
        let mut out = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io_error("list", &self.dir))? {
            let entry = entry.map_err(io_error("list", &self.dir))?;
            let Some(hash) = entry.file_name().to_str().and_then(parse_name) else { continue };
            let meta = entry.metadata().map_err(io_error("stat", &entry.path()))?;
            if meta.is_file() {
                out.push((hash, meta.len()));
            }
        }
        out.sort();
        Ok(out)
    }

    /// Stores `bytes`, the checkpoint taken after `step`, directly (for checkpoints made inside
    /// the coordinator's process).
    pub fn insert(&mut self, bytes: &[u8], step: u64) -> Result<CheckpointRef, ArtifactError> {
        let hash = transfer::digest(bytes);
        let checkpoint = CheckpointRef { hash, step, size: bytes.len() as u64 };
        let limit = self.config.max_checkpoint_bytes;
        if checkpoint.size > limit {
            return Err(ArtifactError::TooLarge { hash, size: checkpoint.size, limit });
        }
        let tmp = self.staging_path(&hash, "insert");
        let written = File::create(&tmp)
            .and_then(|mut file| file.write_all(bytes).and_then(|()| file.sync_all()))
            .map_err(io_error("write", &tmp));
        if let Err(error) = written.and_then(|()| self.publish(&tmp, &hash)) {
            let _ = fs::remove_file(&tmp);
            return Err(error);
        }
        self.steps.insert(hash, step);
        Ok(checkpoint)
    }

    /// Gives a synced staging file its real name and makes the rename durable.
    fn publish(&mut self, tmp: &Path, hash: &Sha256) -> Result<(), ArtifactError> {
        let path = self.path(hash);
        fs::rename(tmp, &path).map_err(io_error("rename into place", &path))?;
        // The new name reaches the disk only with its directory.
        File::open(&self.dir)
            .and_then(|dir| dir.sync_all())
            .map_err(io_error("sync", &self.dir))?;
        self.verified.remove(hash);
        Ok(())
    }

    /// The whole checkpoint `hash`, verified against its name.
    pub fn read(&mut self, hash: &Sha256) -> Result<Vec<u8>, ArtifactError> {
        let path = self.path(hash);
        let bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(ArtifactError::Unknown { hash: *hash });
            }
            Err(e) => return Err(io_error("read", &path)(e)),
        };
        let actual = transfer::digest(&bytes);
        if actual != *hash {
            let detail = format!("its {} bytes hash to {}", bytes.len(), actual.hex());
            return Err(self.discard(hash, detail));
        }
        Ok(bytes)
    }

    /// Removes a corrupt file and names it.
    fn discard(&mut self, hash: &Sha256, detail: String) -> ArtifactError {
        let path = self.path(hash);
        tracing::warn!(path = %path.display(), %detail, "removing a corrupt checkpoint");
        if let Err(error) = fs::remove_file(&path)
            && error.kind() != io::ErrorKind::NotFound
        {
            tracing::warn!(path = %path.display(), %error, "could not remove a corrupt checkpoint");
        }
        self.verified.remove(hash);
        self.steps.remove(hash);
        ArtifactError::Corrupt { hash: *hash, detail }
    }

    /// The serving layout of stored checkpoint `hash` (`None` if not stored), hashing the whole
    /// file the first time it is asked for.
    fn verify(&mut self, hash: &Sha256) -> Result<Option<Layout>, ArtifactError> {
        let path = self.path(hash);
        let size = match fs::metadata(&path) {
            Ok(meta) if meta.is_file() => meta.len(),
            Ok(_) => return Ok(None),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                self.verified.remove(hash);
                return Ok(None);
            }
            Err(e) => return Err(io_error("stat", &path)(e)),
        };
        if let Some(verified) = self.verified.get(hash) {
            let verified_size = verified.layout.size;
            if verified_size == size {
                return Ok(Some(verified.layout));
            }
            let detail = format!("it has {size} bytes, {verified_size} when verified");
            return Err(self.discard(hash, detail));
        }
        let layout = Layout::new(size, self.config.chunk_bytes)
            .map_err(|source| ArtifactError::Layout { hash: *hash, source })?;
        let mut file = File::open(&path).map_err(io_error("open", &path))?;
        let mut whole = sha2::Sha256::new();
        let mut digests = Vec::with_capacity(layout.count as usize);
        let mut buf = vec![0; layout.len(0).unwrap_or(0)];
        for index in 0..layout.count {
            let chunk = &mut buf[..layout.len(index).unwrap_or(0)];
            match file.read_exact(chunk) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                    return Err(self.discard(hash, "it shrank while being read".to_string()));
                }
                Err(e) => return Err(io_error("read", &path)(e)),
            }
            whole.update(&*chunk);
            digests.push(transfer::digest(chunk));
        }
        let actual = Sha256(whole.finalize().into());
        if actual != *hash {
            return Err(self.discard(hash, format!("its {size} bytes hash to {}", actual.hex())));
        }
        self.verified.insert(*hash, Verified { layout, digests });
        Ok(Some(layout))
    }

    /// Serves one chunk of a stored checkpoint. Every chunk read is checked against the digests
    /// taken when the whole file was verified; a mismatch removes the file.
    pub fn on_fetch(&mut self, fetch: &ChunkFetch) -> Result<Chunk, ArtifactError> {
        let (hash, index) = (fetch.hash, fetch.index);
        let layout = self.verify(&hash)?.ok_or(ArtifactError::Unknown { hash })?;
        let range = layout.range(index).ok_or(ArtifactError::OutOfRange {
            hash,
            index,
            count: layout.count,
        })?;
        let path = self.path(&hash);
        let mut data = vec![0; (range.end - range.start) as usize];
        let read = File::open(&path)
            .and_then(|mut file| file.seek(SeekFrom::Start(range.start)).map(|_| file))
            .and_then(|mut file| file.read_exact(&mut data));
        match read {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {
                return Err(self.discard(&hash, format!("chunk {index} is cut short")));
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                self.verified.remove(&hash);
                return Err(ArtifactError::Unknown { hash });
            }
            Err(e) => return Err(io_error("read", &path)(e)),
        }
        let digest = transfer::digest(&data);
        let expected = self.verified.get(&hash).and_then(|v| v.digests.get(index as usize));
        if expected != Some(&digest) {
            let detail = format!("chunk {index} changed since the file was verified");
            return Err(self.discard(&hash, detail));
        }
        let step = self.steps.get(&hash).copied().unwrap_or(0);
        Ok(Chunk {
            checkpoint: CheckpointRef { hash, step, size: layout.size },
            index,
            count: layout.count,
            digest,
            data,
        })
    }

    /// Takes one uploaded chunk.
    ///
    /// Chunks are staged in order. A chunk whose bytes do not match its digest is answered
    /// `CorruptChunk` (send it again). A chunk already staged with the same bytes is answered
    /// `Stored` again, so a resend after a lost ack, or a sender restarting from chunk 0 after
    /// an interruption, continues where the upload stands. A chunk 0 that does not fit the
    /// staged upload starts it afresh; any other chunk the store cannot continue with (no upload
    /// staged, a chunk missing before it, a different layout) is answered `CorruptCheckpoint`:
    /// start over. After the last chunk the whole is hashed: `Complete` once it matches and is
    /// in place, `CorruptCheckpoint` (and the staged bytes dropped) otherwise. A checkpoint
    /// already held is answered `Complete` at once.
    pub fn on_upload(&mut self, upload: &ChunkUpload) -> Result<UploadOutcome, ArtifactError> {
        let chunk = &upload.chunk;
        let checkpoint = chunk.checkpoint;
        let (hash, index) = (checkpoint.hash, chunk.index);
        let reply =
            move |outcome, stored| UploadOutcome { ack: ChunkAck { hash, index, outcome }, stored };
        if transfer::digest(&chunk.data) != chunk.digest {
            return Ok(reply(ChunkOutcome::CorruptChunk, None));
        }
        let limit = self.config.max_checkpoint_bytes;
        if checkpoint.size > limit {
            return Err(ArtifactError::TooLarge { hash, size: checkpoint.size, limit });
        }
        if index >= chunk.count {
            let detail = format!("index {index} of a checkpoint of {} chunks", chunk.count);
            return Err(ArtifactError::InvalidChunk { hash, index, detail });
        }
        match self.verify(&hash) {
            Ok(Some(layout)) if layout.size == checkpoint.size => {
                self.drop_upload(&hash);
                self.steps.entry(hash).or_insert(checkpoint.step);
                return Ok(reply(ChunkOutcome::Complete, Some(checkpoint)));
            }
            Ok(Some(layout)) => {
                let detail = format!(
                    "the store holds this checkpoint with {} bytes, the upload claims {}",
                    layout.size, checkpoint.size
                );
                return Err(ArtifactError::InvalidChunk { hash, index, detail });
            }
            // Not held, or held corrupt and now removed: this upload replaces it.
            Ok(None) | Err(ArtifactError::Corrupt { .. }) => {}
            Err(error) => return Err(error),
        }
        self.clock += 1;
        let now = self.clock;
        let position = match self.uploads.get(&hash) {
            None => Position::Fresh,
            Some(staged)
                if staged.checkpoint != checkpoint
                    || staged.layout.count != chunk.count
                    || staged.layout.len(index) != Some(chunk.data.len()) =>
            {
                Position::Conflict
            }
            Some(staged) => match (index as usize).cmp(&staged.digests.len()) {
                std::cmp::Ordering::Less if staged.digests[index as usize] == chunk.digest => {
                    Position::Have
                }
                std::cmp::Ordering::Less => Position::Conflict,
                std::cmp::Ordering::Equal => Position::Next,
                std::cmp::Ordering::Greater => Position::Ahead,
            },
        };
        match position {
            Position::Have => {
                if let Some(staged) = self.uploads.get_mut(&hash) {
                    staged.touched = now;
                }
                return Ok(reply(ChunkOutcome::Stored, None));
            }
            Position::Ahead => return Ok(reply(ChunkOutcome::CorruptCheckpoint, None)),
            Position::Next => {}
            Position::Fresh | Position::Conflict => {
                self.drop_upload(&hash);
                if index != 0 {
                    return Ok(reply(ChunkOutcome::CorruptCheckpoint, None));
                }
                self.begin(checkpoint, chunk, now)?;
            }
        }
        let outcome = self.append(&hash, chunk, now)?;
        let stored = (outcome == ChunkOutcome::Complete).then_some(checkpoint);
        Ok(reply(outcome, stored))
    }

    /// Stages a new upload whose chunk 0 is `chunk`, dropping the least recently touched upload
    /// if the staging area is full.
    fn begin(
        &mut self,
        checkpoint: CheckpointRef,
        chunk: &Chunk,
        now: u64,
    ) -> Result<(), ArtifactError> {
        let hash = checkpoint.hash;
        let layout = Layout::infer(checkpoint.size, chunk.count, chunk.data.len())
            .map_err(|e| ArtifactError::InvalidChunk { hash, index: 0, detail: e.to_string() })?;
        while self.uploads.len() >= self.config.max_staged {
            let Some(oldest) = self.uploads.iter().min_by_key(|(_, s)| s.touched).map(|(h, _)| *h)
            else {
                break;
            };
            tracing::warn!(hash = %oldest.hex(), "staging full: dropping the least recent upload");
            self.drop_upload(&oldest);
        }
        let path = self.staging_path(&hash, "part");
        let file = File::create(&path).map_err(io_error("create", &path))?;
        let staged = Staged {
            checkpoint,
            layout,
            digests: Vec::with_capacity(layout.count as usize),
            hasher: sha2::Sha256::new(),
            file,
            path,
            touched: now,
        };
        self.uploads.insert(hash, staged);
        Ok(())
    }

    /// Appends the next chunk of a staged upload; after the last, verifies and publishes it.
    fn append(
        &mut self,
        hash: &Sha256,
        chunk: &Chunk,
        now: u64,
    ) -> Result<ChunkOutcome, ArtifactError> {
        let Some(staged) = self.uploads.get_mut(hash) else {
            return Ok(ChunkOutcome::CorruptCheckpoint);
        };
        if let Err(source) = staged.file.write_all(&chunk.data) {
            let path = staged.path.clone();
            self.drop_upload(hash);
            return Err(ArtifactError::Io { action: "write", path, source });
        }
        staged.hasher.update(&chunk.data);
        staged.digests.push(chunk.digest);
        staged.touched = now;
        if staged.digests.len() < staged.layout.count as usize {
            return Ok(ChunkOutcome::Stored);
        }
        let Some(staged) = self.uploads.remove(hash) else {
            return Ok(ChunkOutcome::CorruptCheckpoint);
        };
        let Staged { checkpoint, hasher, file, path, .. } = staged;
        let actual = Sha256(hasher.finalize().into());
        if actual != *hash {
            tracing::warn!(hash = %hash.hex(), actual = %actual.hex(), "uploaded checkpoint does not match its hash");
            drop(file);
            let _ = fs::remove_file(&path);
            return Ok(ChunkOutcome::CorruptCheckpoint);
        }
        let synced = file.sync_all().map_err(io_error("sync", &path));
        drop(file);
        if let Err(error) = synced.and_then(|()| self.publish(&path, hash)) {
            let _ = fs::remove_file(&path);
            return Err(error);
        }
        self.steps.insert(*hash, checkpoint.step);
        Ok(ChunkOutcome::Complete)
    }

    /// Forgets a staged upload and removes its staging file.
    fn drop_upload(&mut self, hash: &Sha256) {
        if let Some(staged) = self.uploads.remove(hash) {
            drop(staged.file);
            if let Err(error) = fs::remove_file(&staged.path) {
                tracing::debug!(path = %staged.path.display(), %error, "could not remove a staging file");
            }
        }
    }

    /// Deletes every stored checkpoint not in `keep` and returns their hashes. Uploads in
    /// progress and files not named by a hash are left alone.
    pub fn prune(&mut self, keep: &[Sha256]) -> Result<Vec<Sha256>, ArtifactError> {
        let keep: HashSet<&Sha256> = keep.iter().collect();
        let doomed: Vec<Sha256> =
            self.list()?.into_iter().map(|(h, _)| h).filter(|h| !keep.contains(h)).collect();
        self.remove(&doomed)
    }

    /// Deletes the named stored checkpoints (those present) and returns the hashes removed.
    pub fn remove(&mut self, hashes: &[Sha256]) -> Result<Vec<Sha256>, ArtifactError> {
        let mut removed = Vec::new();
        for &hash in hashes {
            let path = self.path(&hash);
            match fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::NotFound => continue,
                Err(e) => return Err(io_error("remove", &path)(e)),
            }
            self.verified.remove(&hash);
            self.steps.remove(&hash);
            removed.push(hash);
        }
        Ok(removed)
    }
}

/// A stored checkpoint as the retention rule sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// The run that made it.
    pub run: Id,
    /// The checkpoint.
    pub checkpoint: CheckpointRef,
    /// Its score where it has one (higher is better, e.g. validation mIoU); NaN counts as none.
    pub score: Option<f64>,
}

/// The checkpoints to keep: per run, the latest (highest step) and the best (highest score; on
/// a tie the later step). Sorted, each once; pass it to [`ArtifactStore::prune`].
pub fn retained(candidates: &[Candidate]) -> Vec<Sha256> {
    let mut latest: HashMap<Id, &Candidate> = HashMap::new();
    let mut best: HashMap<Id, (&Candidate, f64)> = HashMap::new();
    for candidate in candidates {
        let step = candidate.checkpoint.step;
        latest
            .entry(candidate.run)
            .and_modify(|l| {
                if step > l.checkpoint.step {
                    *l = candidate;
                }
            })
            .or_insert(candidate);
        let Some(score) = candidate.score.filter(|s| !s.is_nan()) else { continue };
        best.entry(candidate.run)
            .and_modify(|(b, s)| {
                if score > *s || (score == *s && step > b.checkpoint.step) {
                    *b = candidate;
                    *s = score;
                }
            })
            .or_insert((candidate, score));
    }
    let keep: BTreeSet<Sha256> = latest
        .values()
        .map(|c| c.checkpoint.hash)
        .chain(best.values().map(|(c, _)| c.checkpoint.hash))
        .collect();
    keep.into_iter().collect()
}

/// The scheduler's notice that an attempt's upload completed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StoredCheckpoint {
    /// The uploading attempt.
    pub attempt: Attempt,
    /// What it stored.
    pub checkpoint: CheckpointRef,
}

/// Runs a store operation off the async threads (it hashes and does file I/O).
async fn blocking<T, F>(store: &Arc<Mutex<ArtifactStore>>, operation: F) -> Result<T, ArtifactError>
where
    T: Send + 'static,
    F: FnOnce(&mut ArtifactStore) -> Result<T, ArtifactError> + Send + 'static,
{
    let store = Arc::clone(store);
    tokio::task::spawn_blocking(move || {
        // No store operation panics while holding the lock; were one to, the store's files stay
        // consistent (names change only by rename), so carrying on is safe.
        let mut guard = store.lock().unwrap_or_else(PoisonError::into_inner);
        operation(&mut guard)
    })
    .await
    .map_err(|e| ArtifactError::Internal { detail: e.to_string() })?
}

fn refusal(kind: RefusalKind, text: String) -> Message {
    Message::Refusal(Refusal { kind, text })
}

/// Answers `ckpt/upload` and `ckpt/fetch/*` of `keys` from `store` until the bus closes.
///
/// Uploads from attempts `admit` rejects are refused as stale. Each completed upload is sent on
/// `stored` (also when a resend repeats it: the receiver should treat notices as idempotent).
pub async fn serve<A>(
    bus: &Bus,
    keys: &Keys,
    store: Arc<Mutex<ArtifactStore>>,
    admit: A,
    stored: mpsc::UnboundedSender<StoredCheckpoint>,
) -> Result<(), ArtifactError>
where
    A: Fn(&Attempt) -> bool,
{
    let mut uploads = bus.serve(&keys.checkpoint_upload()).await?;
    let mut fetches = bus.serve(&keys.checkpoint_fetch_any()).await?;
    loop {
        let (mut request, on_upload_key) = tokio::select! {
            Some(request) = uploads.next() => (request, true),
            Some(request) = fetches.next() => (request, false),
            else => return Ok(()),
        };
        let message = std::mem::replace(&mut request.message, Message::Ack);
        let answer = match (on_upload_key, message) {
            (true, Message::ChunkUpload(upload)) if !admit(&upload.attempt) => refusal(
                RefusalKind::StaleAttempt,
                format!(
                    "attempt {} of {} was fenced off; its uploads are refused",
                    upload.attempt.number, upload.attempt.work
                ),
            ),
            (true, Message::ChunkUpload(upload)) => {
                let attempt = upload.attempt;
                match blocking(&store, move |s| s.on_upload(&upload)).await {
                    Ok(outcome) => {
                        if let Some(checkpoint) = outcome.stored
                            && stored.send(StoredCheckpoint { attempt, checkpoint }).is_err()
                        {
                            tracing::debug!("nobody listens for stored checkpoints");
                        }
                        Message::ChunkAck(outcome.ack)
                    }
                    Err(error) => Message::Refusal(error.refusal()),
                }
            }
            (false, Message::ChunkFetch(fetch))
                if keys.parse_checkpoint_fetch(request.key()) != Some(fetch.hash) =>
            {
                refusal(
                    RefusalKind::Invalid,
                    format!("a fetch of {} sent on {}", fetch.hash.hex(), request.key()),
                )
            }
            (false, Message::ChunkFetch(fetch)) => {
                match blocking(&store, move |s| s.on_fetch(&fetch)).await {
                    Ok(chunk) => Message::Chunk(chunk),
                    Err(error) => Message::Refusal(error.refusal()),
                }
            }
            (_, other) => refusal(
                RefusalKind::Invalid,
                format!("{} is not served on {}", other.kind(), request.key()),
            ),
        };
        if let Err(error) = request.reply(&answer).await {
            tracing::warn!(%error, "could not answer a checkpoint request");
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use protocol::BusConfig;
    use protocol::transfer::{Chunker, TransferError, TransferOptions, fetch, upload};

    use super::*;

    /// A fresh folder under the system temp dir, removed when dropped.
    fn temp_dir(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new().prefix(&format!("artifacts-{name}-")).tempdir().unwrap()
    }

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

    const ATTEMPT: Attempt = Attempt { work: Id([4; 16]), number: 1 };

    fn small() -> StoreConfig {
        StoreConfig { chunk_bytes: 1000, ..StoreConfig::default() }
    }

    fn up(chunk: Chunk) -> ChunkUpload {
        ChunkUpload { attempt: ATTEMPT, chunk }
    }

    fn outcome(store: &mut ArtifactStore, chunk: Chunk) -> ChunkOutcome {
        store.on_upload(&up(chunk)).unwrap().ack.outcome
    }

    fn staging_files(store: &ArtifactStore) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(&store.staging)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    /// Every chunk of `hash` through `on_fetch`, joined.
    fn fetch_all(store: &mut ArtifactStore, hash: Sha256) -> Result<Vec<u8>, ArtifactError> {
        let first = store.on_fetch(&ChunkFetch { hash, index: 0 })?;
        let mut bytes = first.data.clone();
        for index in 1..first.count {
            let chunk = store.on_fetch(&ChunkFetch { hash, index })?;
            assert_eq!(chunk.digest, transfer::digest(&chunk.data));
            bytes.extend_from_slice(&chunk.data);
        }
        Ok(bytes)
    }

    #[test]
    fn an_upload_is_staged_in_order_then_published_under_its_hash() {
        let dir = temp_dir("publish");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let bytes = random_bytes(3500, 1);
        let chunker = Chunker::new(&bytes, 70, 1024).unwrap();
        let checkpoint = chunker.checkpoint();
        let chunks: Vec<Chunk> = chunker.chunks().collect();
        assert_eq!(chunks.len(), 4);
        for chunk in &chunks[..3] {
            let answer = store.on_upload(&up(chunk.clone())).unwrap();
            assert_eq!(
                answer,
                UploadOutcome {
                    ack: ChunkAck {
                        hash: checkpoint.hash,
                        index: chunk.index,
                        outcome: ChunkOutcome::Stored
                    },
                    stored: None
                }
            );
            // Nothing under the real name until the whole has verified.
            assert!(!store.contains(&checkpoint.hash));
        }
        assert_eq!(staging_files(&store), [format!("{}.part", checkpoint.hash.hex())]);
        let last = store.on_upload(&up(chunks[3].clone())).unwrap();
        assert_eq!(last.ack.outcome, ChunkOutcome::Complete);
        assert_eq!(last.stored, Some(checkpoint));

        let path = dir.path().join("artifacts").join(checkpoint.hash.hex());
        assert_eq!(store.path(&checkpoint.hash), path);
        assert_eq!(fs::read(&path).unwrap(), bytes);
        assert!(staging_files(&store).is_empty());
        assert_eq!(store.staged(), 0);
        assert_eq!(store.list().unwrap(), [(checkpoint.hash, 3500)]);
        assert_eq!(store.read(&checkpoint.hash).unwrap(), bytes);
        // Served in the store's own 1000-byte chunks, carrying the uploaded step.
        let chunk = store.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 3 }).unwrap();
        assert_eq!((chunk.count, chunk.data.len(), chunk.checkpoint), (4, 500, checkpoint));
        assert_eq!(fetch_all(&mut store, checkpoint.hash).unwrap(), bytes);
        let err = store.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 4 }).unwrap_err();
        assert!(matches!(err, ArtifactError::OutOfRange { index: 4, count: 4, .. }), "{err}");

        // Uploading it again ends at the first chunk.
        let again = store.on_upload(&up(chunks[0].clone())).unwrap();
        assert_eq!((again.ack.outcome, again.stored), (ChunkOutcome::Complete, Some(checkpoint)));
    }

    #[test]
    fn a_damaged_chunk_is_answered_corrupt_and_its_resend_is_taken() {
        let dir = temp_dir("damaged");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let bytes = random_bytes(2500, 2);
        let chunks: Vec<Chunk> = Chunker::new(&bytes, 1, 1000).unwrap().chunks().collect();
        assert_eq!(outcome(&mut store, chunks[0].clone()), ChunkOutcome::Stored);
        let mut damaged = chunks[1].clone();
        damaged.data[999] ^= 0x80;
        assert_eq!(outcome(&mut store, damaged), ChunkOutcome::CorruptChunk);
        assert_eq!(outcome(&mut store, chunks[1].clone()), ChunkOutcome::Stored);
        assert_eq!(outcome(&mut store, chunks[2].clone()), ChunkOutcome::Complete);
        assert_eq!(store.read(&chunks[0].checkpoint.hash).unwrap(), bytes);
    }

    #[test]
    fn a_whole_that_does_not_match_its_hash_is_discarded() {
        let dir = temp_dir("whole");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let bytes = random_bytes(2500, 3);
        let claimed = Sha256([0x11; 32]);
        for mut chunk in Chunker::new(&bytes, 1, 1000).unwrap().chunks() {
            chunk.checkpoint.hash = claimed;
            let expected = if chunk.index < 2 {
                ChunkOutcome::Stored
            } else {
                ChunkOutcome::CorruptCheckpoint
            };
            assert_eq!(outcome(&mut store, chunk), expected);
        }
        assert!(!store.contains(&claimed));
        assert!(staging_files(&store).is_empty());
        assert_eq!(store.staged(), 0);
        assert!(store.list().unwrap().is_empty());
    }

    #[test]
    fn an_interrupted_upload_continues_or_starts_afresh_and_lost_state_means_start_over() {
        let dir = temp_dir("interrupted");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let bytes = random_bytes(8000, 4);
        let chunker = Chunker::new(&bytes, 9, 1000).unwrap();
        let chunks: Vec<Chunk> = chunker.chunks().collect();
        for chunk in &chunks[..3] {
            assert_eq!(outcome(&mut store, chunk.clone()), ChunkOutcome::Stored);
        }
        // A chunk beyond the next one: a chunk was lost, start over.
        assert_eq!(outcome(&mut store, chunks[5].clone()), ChunkOutcome::CorruptCheckpoint);
        // The sender restarts from chunk 0: what is staged is acknowledged, the rest appended.
        for chunk in &chunks[..7] {
            assert_eq!(outcome(&mut store, chunk.clone()), ChunkOutcome::Stored);
        }
        assert_eq!(outcome(&mut store, chunks[7].clone()), ChunkOutcome::Complete);
        assert_eq!(store.read(&chunker.checkpoint().hash).unwrap(), bytes);

        // Another checkpoint, interrupted, then resent in another chunk size: chunk 0 does not
        // fit the staged upload, so the upload starts afresh.
        let other = random_bytes(5000, 5);
        let first = Chunker::new(&other, 2, 1000).unwrap();
        let second = Chunker::new(&other, 2, 2048).unwrap();
        for chunk in first.chunks().take(2) {
            assert_eq!(outcome(&mut store, chunk), ChunkOutcome::Stored);
        }
        let outcomes: Vec<ChunkOutcome> = second.chunks().map(|c| outcome(&mut store, c)).collect();
        assert_eq!(outcomes, [ChunkOutcome::Stored, ChunkOutcome::Stored, ChunkOutcome::Complete]);
        assert_eq!(store.read(&first.checkpoint().hash).unwrap(), other);

        // A coordinator restart loses staged uploads: their files go, their senders start over.
        let third = random_bytes(3000, 6);
        let chunks: Vec<Chunk> = Chunker::new(&third, 3, 1000).unwrap().chunks().collect();
        assert_eq!(outcome(&mut store, chunks[0].clone()), ChunkOutcome::Stored);
        drop(store);
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        assert!(staging_files(&store).is_empty());
        assert_eq!(outcome(&mut store, chunks[1].clone()), ChunkOutcome::CorruptCheckpoint);
        let outcomes: Vec<ChunkOutcome> =
            chunks.into_iter().map(|c| outcome(&mut store, c)).collect();
        assert_eq!(outcomes, [ChunkOutcome::Stored, ChunkOutcome::Stored, ChunkOutcome::Complete]);
    }

    #[test]
    fn staging_is_bounded_by_dropping_the_least_recent_upload() {
        let dir = temp_dir("bounded");
        let config = StoreConfig { max_staged: 2, ..small() };
        let mut store = ArtifactStore::open(dir.path(), config).unwrap();
        let payloads: Vec<Vec<u8>> = (0..3).map(|i| random_bytes(2000, 10 + i)).collect();
        let chunkers: Vec<Chunker> =
            payloads.iter().map(|b| Chunker::new(b, 1, 1000).unwrap()).collect();
        for chunker in &chunkers {
            assert_eq!(outcome(&mut store, chunker.chunk(0).unwrap()), ChunkOutcome::Stored);
            assert!(store.staged() <= 2);
        }
        assert_eq!(staging_files(&store).len(), 2);
        // The first upload was dropped: its next chunk is told to start over; the others finish.
        assert_eq!(
            outcome(&mut store, chunkers[0].chunk(1).unwrap()),
            ChunkOutcome::CorruptCheckpoint
        );
        for chunker in &chunkers[1..] {
            assert_eq!(outcome(&mut store, chunker.chunk(1).unwrap()), ChunkOutcome::Complete);
        }
    }

    #[test]
    fn invalid_and_oversized_uploads_are_errors_that_name_the_checkpoint() {
        let dir = temp_dir("invalid");
        let config = StoreConfig { max_checkpoint_bytes: 4000, ..small() };
        let mut store = ArtifactStore::open(dir.path(), config).unwrap();
        let bytes = random_bytes(5000, 7);
        let mut chunk = Chunker::new(&bytes, 1, 1000).unwrap().chunk(0).unwrap();
        let err = store.on_upload(&up(chunk.clone())).unwrap_err();
        assert!(matches!(err, ArtifactError::TooLarge { size: 5000, limit: 4000, .. }), "{err}");
        assert!(err.to_string().contains(&chunk.checkpoint.hash.hex()));

        chunk.checkpoint.size = 3000;
        chunk.index = 5;
        let err = store.on_upload(&up(chunk.clone())).unwrap_err();
        assert!(matches!(err, ArtifactError::InvalidChunk { index: 5, .. }), "{err}");
        // Chunk 0 claiming a count that its length and the size cannot make.
        chunk.index = 0;
        chunk.count = 2;
        let err = store.on_upload(&up(chunk)).unwrap_err();
        assert!(err.to_string().contains("2 chunks announced"), "{err}");
        assert_eq!(err.refusal().kind, RefusalKind::Invalid);
        assert_eq!(store.staged(), 0);
    }

    #[test]
    fn a_corrupt_file_is_detected_on_fetch_and_on_read_and_removed() {
        let dir = temp_dir("corrupt");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let bytes = random_bytes(4500, 8);
        let checkpoint = store.insert(&bytes, 12).unwrap();
        let path = store.path(&checkpoint.hash);

        // Damaged after it was verified and served once: the chunk read no longer matches.
        assert_eq!(fetch_all(&mut store, checkpoint.hash).unwrap(), bytes);
        let mut damaged = bytes.clone();
        damaged[2100] ^= 4;
        fs::write(&path, &damaged).unwrap();
        assert!(store.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 1 }).is_ok());
        let err = store.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 2 }).unwrap_err();
        assert!(
            matches!(&err, ArtifactError::Corrupt { detail, .. } if detail.contains("chunk 2"))
        );
        assert!(err.to_string().contains(&checkpoint.hash.hex()), "{err}");
        assert_eq!(err.refusal().kind, RefusalKind::Unknown);
        assert!(!path.exists());
        let err = store.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 0 }).unwrap_err();
        assert!(matches!(err, ArtifactError::Unknown { .. }), "{err}");

        // Damaged before any fetch, seen by a store that never verified it: the whole hash.
        fs::write(&path, &damaged).unwrap();
        let mut fresh = ArtifactStore::open(dir.path(), small()).unwrap();
        let err = fresh.on_fetch(&ChunkFetch { hash: checkpoint.hash, index: 3 }).unwrap_err();
        assert!(
            matches!(&err, ArtifactError::Corrupt { detail, .. } if detail.contains("hash to"))
        );
        assert!(!path.exists());

        // Cut short, and through `read`.
        fs::write(&path, &bytes[..4000]).unwrap();
        assert!(matches!(fresh.read(&checkpoint.hash), Err(ArtifactError::Corrupt { .. })));
        assert!(!path.exists());
        assert!(matches!(fresh.read(&checkpoint.hash), Err(ArtifactError::Unknown { .. })));

        // A new upload of the same checkpoint repairs it.
        for chunk in Chunker::new(&bytes, 12, 1000).unwrap().chunks() {
            fresh.on_upload(&up(chunk)).unwrap();
        }
        assert_eq!(fresh.read(&checkpoint.hash).unwrap(), bytes);
    }

    #[test]
    fn retention_keeps_each_runs_latest_and_best() {
        let cp = |tag: u8, step| CheckpointRef { hash: Sha256([tag; 32]), step, size: 1 };
        let (a, b) = (Id([1; 16]), Id([2; 16]));
        let candidates = [
            Candidate { run: a, checkpoint: cp(1, 100), score: Some(0.40) },
            Candidate { run: a, checkpoint: cp(2, 200), score: Some(0.55) },
            Candidate { run: a, checkpoint: cp(3, 300), score: Some(0.50) },
            Candidate { run: a, checkpoint: cp(4, 400), score: None },
            Candidate { run: b, checkpoint: cp(5, 100), score: Some(0.30) },
            Candidate { run: b, checkpoint: cp(6, 200), score: Some(f64::NAN) },
            Candidate { run: b, checkpoint: cp(7, 150), score: Some(0.30) },
        ];
        // a: latest 4 (step 400), best 2 (0.55). b: latest 6 (step 200, NaN score ignored),
        // best 7 (ties with 5 at 0.30, later step wins).
        let keep = retained(&candidates);
        assert_eq!(keep, [Sha256([2; 32]), Sha256([4; 32]), Sha256([6; 32]), Sha256([7; 32])]);
        assert!(retained(&[]).is_empty());
        // One checkpoint that is both latest and best is kept once.
        let only = [Candidate { run: a, checkpoint: cp(9, 1), score: Some(1.0) }];
        assert_eq!(retained(&only), [Sha256([9; 32])]);
    }

    #[test]
    fn prune_deletes_only_hash_named_files_not_kept() {
        let dir = temp_dir("prune");
        let mut store = ArtifactStore::open(dir.path(), small()).unwrap();
        let kept = store.insert(b"kept", 1).unwrap();
        let gone = store.insert(b"gone", 2).unwrap();
        let also_gone = store.insert(b"also gone", 3).unwrap();
        // Not ours: a note, an upper-case hex name, a staged upload.
        fs::write(store.dir().join("notes.txt"), "x").unwrap();
        let upper = store.dir().join(gone.hash.hex().to_uppercase());
        fs::write(&upper, "y").unwrap();
        let staged = Chunker::new(&[7; 3000], 1, 1000).unwrap();
        assert_eq!(outcome(&mut store, staged.chunk(0).unwrap()), ChunkOutcome::Stored);

        let mut removed = store.prune(&[kept.hash]).unwrap();
        removed.sort();
        let mut expected = vec![gone.hash, also_gone.hash];
        expected.sort();
        assert_eq!(removed, expected);
        assert_eq!(store.list().unwrap(), [(kept.hash, 4)]);
        assert!(store.dir().join("notes.txt").exists() && upper.exists());
        assert_eq!(store.staged(), 1);
        assert_eq!(outcome(&mut store, staged.chunk(1).unwrap()), ChunkOutcome::Stored);
        assert_eq!(outcome(&mut store, staged.chunk(2).unwrap()), ChunkOutcome::Complete);
        assert!(matches!(
            store.on_fetch(&ChunkFetch { hash: gone.hash, index: 0 }),
            Err(ArtifactError::Unknown { .. })
        ));
    }

    #[test]
    fn bad_configurations_are_refused() {
        let dir = temp_dir("config");
        for config in [
            StoreConfig { chunk_bytes: 0, ..StoreConfig::default() },
            StoreConfig {
                chunk_bytes: protocol::transfer::MAX_CHUNK_BYTES + 1,
                ..StoreConfig::default()
            },
            StoreConfig { max_staged: 0, ..StoreConfig::default() },
        ] {
            let err = ArtifactStore::open(dir.path(), config).err().expect("must be refused");
            assert!(matches!(err, ArtifactError::Config { .. }), "{err}");
        }
    }

    // ---- over the bus ----

    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
    }

    fn opts() -> TransferOptions {
        TransferOptions {
            timeout: Duration::from_secs(5),
            backoff: Duration::from_millis(10),
            ..TransferOptions::default()
        }
    }

    /// Waits until a fetch on `keys` reaches a store (an unknown hash is refused).
    async fn wait_for_route(bus: &Bus, keys: &Keys) {
        let hash = Sha256([0; 32]);
        let probe = Message::ChunkFetch(ChunkFetch { hash, index: 0 });
        let start = Instant::now();
        while !matches!(
            bus.query(&keys.checkpoint_fetch(&hash), &probe, Duration::from_secs(1)).await,
            Err(BusError::Refused { .. })
        ) {
            assert!(start.elapsed() < Duration::from_secs(10), "store not reachable in 10 s");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    struct Served {
        client: Bus,
        keys: Keys,
        store: Arc<Mutex<ArtifactStore>>,
        stored: mpsc::UnboundedReceiver<StoredCheckpoint>,
        endpoint: String,
    }

    /// The store served on one session (uploads of attempt numbers above `fenced` only), and a
    /// client session connected to it.
    async fn served(dir: &Path, fenced: u32) -> Served {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let server =
            Bus::open(&BusConfig { listen: vec![endpoint.clone()], ..BusConfig::default() })
                .await
                .unwrap();
        let client =
            Bus::open(&BusConfig { connect: vec![endpoint.clone()], ..BusConfig::default() })
                .await
                .unwrap();
        let keys = Keys::new("artifacts-test").unwrap();
        let store = Arc::new(Mutex::new(ArtifactStore::open(dir, StoreConfig::default()).unwrap()));
        let (tx, stored) = mpsc::unbounded_channel();
        let (server_keys, server_store) = (keys.clone(), Arc::clone(&store));
        tokio::spawn(async move {
            let admit = move |attempt: &Attempt| attempt.number > fenced;
            serve(&server, &server_keys, server_store, admit, tx).await.unwrap();
        });
        wait_for_route(&client, &keys).await;
        Served { client, keys, store, stored, endpoint }
    }

    /// A session between the client and the store that forwards checkpoint queries from `front`
    /// to `back`, letting `tamper` change each upload before it goes on and each fetched chunk
    /// before it comes back; returns the chunk indices it saw, as (upload?, index).
    async fn relay(
        upstream: &str,
        front: Keys,
        back: Keys,
        tamper: impl Fn(&mut Message, u32) + Send + 'static,
    ) -> (String, Arc<Mutex<Vec<(bool, u32)>>>) {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let bus = Bus::open(&BusConfig {
            listen: vec![endpoint.clone()],
            connect: vec![upstream.to_string()],
            ..BusConfig::default()
        })
        .await
        .unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::clone(&seen);
        let mut uploads = bus.serve(&front.checkpoint_upload()).await.unwrap();
        let mut fetches = bus.serve(&front.checkpoint_fetch_any()).await.unwrap();
        tokio::spawn(async move {
            let mut counts: HashMap<(bool, u32), u32> = HashMap::new();
            loop {
                let mut request = tokio::select! {
                    Some(r) = uploads.next() => r,
                    Some(r) = fetches.next() => r,
                    else => break,
                };
                let (key, is_upload, index) = match &request.message {
                    Message::ChunkUpload(u) => (back.checkpoint_upload(), true, u.chunk.index),
                    Message::ChunkFetch(f) => (back.checkpoint_fetch(&f.hash), false, f.index),
                    _ => continue,
                };
                log.lock().unwrap().push((is_upload, index));
                let n = counts.entry((is_upload, index)).or_default();
                *n += 1;
                if is_upload {
                    tamper(&mut request.message, *n);
                }
                let mut answer =
                    match bus.query(&key, &request.message, Duration::from_secs(5)).await {
                        Ok(answer) => answer,
                        Err(error) => Message::Refusal(Refusal {
                            kind: RefusalKind::Invalid,
                            text: error.to_string(),
                        }),
                    };
                if !is_upload {
                    tamper(&mut answer, *n);
                }
                request.reply(&answer).await.unwrap();
            }
        });
        (endpoint, seen)
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn five_mib_round_trip_through_the_store_and_the_scheduler_is_told() {
        let dir = temp_dir("bus-roundtrip");
        let mut s = served(dir.path(), 0).await;
        let bytes = random_bytes(5 << 20, 20);
        let checkpoint = upload(&s.client, &s.keys, ATTEMPT, 500, &bytes, &opts()).await.unwrap();
        assert_eq!(checkpoint.hash, transfer::digest(&bytes));
        let notice = tokio::time::timeout(Duration::from_secs(5), s.stored.recv()).await.unwrap();
        assert_eq!(notice, Some(StoredCheckpoint { attempt: ATTEMPT, checkpoint }));
        assert_eq!(fs::read(s.store.lock().unwrap().path(&checkpoint.hash)).unwrap(), bytes);

        let fetched = fetch(&s.client, &s.keys, &checkpoint, &opts()).await.unwrap();
        assert!(fetched == bytes, "fetched bytes differ");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn chunks_damaged_in_flight_are_rejected_and_sent_again() {
        let dir = temp_dir("bus-damaged");
        let s = served(dir.path(), 0).await;
        let front = Keys::new("artifacts-front").unwrap();
        // The first pass of upload chunk 2 and of fetched chunk 1 get one byte flipped.
        let (endpoint, seen) = relay(&s.endpoint, front.clone(), s.keys.clone(), |m, n| match m {
            Message::ChunkUpload(u) if u.chunk.index == 2 && n == 1 => u.chunk.data[10] ^= 1,
            Message::Chunk(c) if c.index == 1 && n == 1 => c.data[10] ^= 1,
            _ => {}
        })
        .await;
        let client = Bus::open(&BusConfig { connect: vec![endpoint], ..BusConfig::default() })
            .await
            .unwrap();
        wait_for_route(&client, &front).await;
        seen.lock().unwrap().clear();

        let bytes = random_bytes(3 << 20, 21);
        let checkpoint = upload(&client, &front, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
        let fetched = fetch(&client, &front, &checkpoint, &opts()).await.unwrap();
        assert!(fetched == bytes, "fetched bytes differ");
        let seen = seen.lock().unwrap().clone();
        let ups: Vec<u32> = seen.iter().filter(|(u, _)| *u).map(|(_, i)| *i).collect();
        let downs: Vec<u32> = seen.iter().filter(|(u, _)| !*u).map(|(_, i)| *i).collect();
        assert_eq!(ups, [0, 1, 2, 2]);
        assert_eq!(downs, [0, 1, 1, 2]);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_corrupt_store_file_fails_the_fetch_by_name() {
        let dir = temp_dir("bus-corrupt");
        let s = served(dir.path(), 0).await;
        let bytes = random_bytes(3 << 20, 22);
        let checkpoint = upload(&s.client, &s.keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
        let path = s.store.lock().unwrap().path(&checkpoint.hash);
        let mut damaged = bytes.clone();
        damaged[(2 << 20) + 5] ^= 1;
        fs::write(&path, &damaged).unwrap();

        let err = fetch(&s.client, &s.keys, &checkpoint, &opts()).await.unwrap_err();
        match &err {
            TransferError::Refused { hash, index: 0, reason } => {
                assert_eq!(*hash, checkpoint.hash);
                assert!(reason.contains("corrupt") && reason.contains("removed"), "{reason}");
            }
            other => panic!("expected a refusal, got {other:?}"),
        }
        assert!(err.to_string().contains(&checkpoint.hash.hex()), "{err}");
        assert!(!path.exists());
        // The trainer's next upload puts it back.
        upload(&s.client, &s.keys, ATTEMPT, 1, &bytes, &opts()).await.unwrap();
        assert!(fetch(&s.client, &s.keys, &checkpoint, &opts()).await.unwrap() == bytes);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_upload_interrupted_midway_is_restarted_by_the_next_attempt_and_completes() {
        let dir = temp_dir("bus-interrupted");
        let mut s = served(dir.path(), 0).await;
        let bytes = random_bytes(4 << 20, 23);
        let chunker = Chunker::new(&bytes, 40, transfer::DEFAULT_CHUNK_BYTES).unwrap();
        for chunk in chunker.chunks().take(2) {
            let message = Message::ChunkUpload(ChunkUpload { attempt: ATTEMPT, chunk });
            let reply =
                s.client.query(&s.keys.checkpoint_upload(), &message, Duration::from_secs(5)).await;
            assert!(
                matches!(&reply, Ok(Message::ChunkAck(a)) if a.outcome == ChunkOutcome::Stored),
                "{reply:?}"
            );
        }
        assert_eq!(s.store.lock().unwrap().staged(), 1);
        let second = Attempt { number: 2, ..ATTEMPT };
        let checkpoint = upload(&s.client, &s.keys, second, 40, &bytes, &opts()).await.unwrap();
        assert_eq!(checkpoint, chunker.checkpoint());
        let notice = tokio::time::timeout(Duration::from_secs(5), s.stored.recv()).await.unwrap();
        assert_eq!(notice, Some(StoredCheckpoint { attempt: second, checkpoint }));
        assert!(fetch(&s.client, &s.keys, &checkpoint, &opts()).await.unwrap() == bytes);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn unknown_hashes_stale_attempts_and_misdirected_messages_are_refused() {
        let dir = temp_dir("bus-refusals");
        let s = served(dir.path(), 1).await;
        let unknown = CheckpointRef { hash: Sha256([0xab; 32]), step: 3, size: 100 };
        let err = fetch(&s.client, &s.keys, &unknown, &opts()).await.unwrap_err();
        match &err {
            TransferError::Refused { hash, index: 0, reason } => {
                assert_eq!(*hash, unknown.hash);
                assert_eq!(
                    *reason,
                    format!("no checkpoint {} in the artifact store", unknown.hash.hex())
                );
            }
            other => panic!("expected a refusal, got {other:?}"),
        }

        // Attempt 1 is fenced off.
        let err = upload(&s.client, &s.keys, ATTEMPT, 1, b"stale", &opts()).await.unwrap_err();
        assert!(
            matches!(&err, TransferError::Refused { index: 0, reason, .. } if reason.contains("fenced")),
            "{err:?}"
        );
        assert!(s.store.lock().unwrap().list().unwrap().is_empty());
        let fresh = Attempt { number: 2, ..ATTEMPT };
        upload(&s.client, &s.keys, fresh, 1, b"fresh", &opts()).await.unwrap();

        // A fetch on one hash's key asking for another, and a message the keys do not serve.
        let wrong = Message::ChunkFetch(ChunkFetch { hash: Sha256([1; 32]), index: 0 });
        let timeout = Duration::from_secs(5);
        let err = s.client.query(&s.keys.checkpoint_fetch(&Sha256([2; 32])), &wrong, timeout).await;
        assert!(
            matches!(&err, Err(BusError::Refused { reason, .. }) if reason.contains("sent on"))
        );
        let err = s.client.query(&s.keys.checkpoint_upload(), &Message::Ack, timeout).await;
        assert!(
            matches!(&err, Err(BusError::Refused { reason, .. }) if reason.contains("Ack is not served")),
            "{err:?}"
        );
    }
}
