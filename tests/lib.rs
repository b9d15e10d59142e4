//! The test kit of the integration tests: paths into the workspace, free loopback ports, waiting
//! on a condition with a deadline instead of a bare sleep, reproducible random bytes, temporary
//! folders and the `sweep` binary.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A path relative to the workspace root, as a `PathBuf`.
///
/// A macro, not a function: it expands `CARGO_MANIFEST_DIR` in the test binary that uses it.
/// This library's build may be shared with another checkout through the target dir, and paths
/// such as `cluster/` or `tests/malformed/` must be those of the checkout under test.
#[macro_export]
macro_rules! workspace_path {
    ($relative:expr) => {
        ::std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join($relative)
    };
}

/// Where [`free_port`] looks: below the kernel's ephemeral range (Linux's starts at 32768,
/// Windows' and macOS' at 49152), so that no outgoing connection of a test running beside it
/// (every Zenoh client session makes some) is given the port before its listener binds it.
const PORTS: std::ops::Range<u32> = 20_000..32_000;

/// A loopback TCP port that was free a moment ago (bound and released), never the same one twice
/// in a process. Each process starts at its own place in [`PORTS`], so that test processes
/// running side by side seldom try the same ports.
pub fn free_port() -> std::io::Result<u16> {
    static NEXT: AtomicU32 = AtomicU32::new(u32::MAX);
    let span = PORTS.end - PORTS.start;
    if NEXT.load(Ordering::Relaxed) == u32::MAX {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let start = std::process::id().wrapping_mul(7919).wrapping_add(nanos) % span;
        let _ = NEXT.compare_exchange(u32::MAX, start, Ordering::Relaxed, Ordering::Relaxed);
    }
    let mut last = None;
    for _ in 0..span {
        let offset = NEXT.fetch_add(1, Ordering::Relaxed) % span;
        let port = u16::try_from(PORTS.start + offset).unwrap_or(u16::MAX);
        match std::net::TcpListener::bind(("127.0.0.1", port)) {
            Ok(listener) => return Ok(listener.local_addr()?.port()),
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no free port")))
}

/// A loopback TCP endpoint on a port that was free a moment ago.
pub fn free_endpoint() -> std::io::Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", free_port()?))
}

/// Polls `attempt` every 20 ms until it yields a value; `None` once `limit` has passed.
pub async fn eventually<T, F, Fut>(limit: Duration, mut attempt: F) -> Option<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let start = Instant::now();
    loop {
        if let Some(value) = attempt().await {
            return Some(value);
        }
        if start.elapsed() >= limit {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Polls `attempt` every 50 ms until it yields a value; `None` once `limit` has passed. The
/// blocking twin of [`eventually`], for tests that drive processes.
pub fn wait_until<T>(limit: Duration, mut attempt: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(value) = attempt() {
            return Some(value);
        }
        if start.elapsed() >= limit {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `len` bytes from `StdRng` seeded with `seed`: incompressible and the same on every run.
pub fn random_bytes(len: usize, seed: u64) -> Vec<u8> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut bytes = vec![0u8; len];
    rng.fill(&mut bytes[..]);
    bytes
}

/// A fresh folder under the system temp dir, named after `tag`, removed when dropped.
pub fn temp_dir(tag: &str) -> std::io::Result<tempfile::TempDir> {
    tempfile::Builder::new().prefix(&format!("sweep-{tag}-")).tempdir()
}

/// The `sweep` binary cargo built beside the test executable (`target/<profile>/sweep`).
///
/// Cargo builds a package's binaries only for that package's own integration tests:
/// `cargo test --workspace` builds it (through `coordinator/tests/sweep_binary.rs`), while
/// `cargo test -p integration` alone does not and may run an older one.
pub fn sweep_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("the test's own path: {e}"));
    let Some(dir) = exe.parent().and_then(|deps| deps.parent()) else {
        panic!("{} is not in target/<profile>/deps", exe.display())
    };
    let bin = dir.join(format!("sweep{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} is missing: `cargo test -p integration` does not build it; run \
         `cargo build -p coordinator --bin sweep` first, or `cargo test --workspace`",
        bin.display()
    );
    bin
}
