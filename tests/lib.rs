//! Helpers shared by the integration tests: paths into the workspace, free loopback ports, and
//! waiting on a condition with a deadline instead of a bare sleep.

use std::path::PathBuf;
use std::time::{Duration, Instant};

/// A path relative to the workspace root.
pub fn workspace_path(relative: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(relative)
}

/// A loopback TCP endpoint on a port that was free a moment ago.
pub fn free_endpoint() -> std::io::Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    Ok(format!("tcp/127.0.0.1:{port}"))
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

/// The `sweep` binary cargo built beside the test executable (`target/<profile>/sweep`).
pub fn sweep_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its own path");
    let dir = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps/<test>");
    let bin = dir.join(format!("sweep{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} is missing: build it first (`cargo test --workspace` builds it)",
        bin.display()
    );
    bin
}
