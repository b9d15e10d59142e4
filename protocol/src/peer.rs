//! The peer side of the protocol, shared by trainer and evaluator peers: introduce yourself, ask
//! for work, report on an attempt, keep the peer's liveliness token up (it stands for all the
//! peer's attempts), and ride out a coordinator that is restarting (every request is retried
//! until it answers or the peer is told to stop).
//!
//! What to do with the work is the caller's business (`trainer::peer`, `evaluator::peer`).

use std::time::Duration;

use tokio::sync::watch;

use crate::bus::{Bus, BusError, Token};
use crate::keys::Keys;
use crate::message::{
    Attempt, Failure, FailureKind, Id, Message, PeerHello, Progress, Role, RunFailed, Welcome,
    Work, WorkRequest,
};

/// How long one request waits for the coordinator before it is sent again.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);
/// Pause between retries of a request the coordinator did not answer.
pub const RETRY_PAUSE: Duration = Duration::from_millis(500);
/// How long a stopping peer keeps trying to deliver its last report; the lease covers the rest.
pub const LAST_REPORT_DEADLINE: Duration = Duration::from_secs(15);

/// Why a peer request gave up.
#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    /// The coordinator said no; for an attempt this means it was fenced (or never existed).
    #[error("the coordinator refused: {0}")]
    Refused(String),
    /// The peer is shutting down.
    #[error("shutting down")]
    Stopped,
    /// The bus itself failed (not a timeout).
    #[error(transparent)]
    Bus(BusError),
    /// The coordinator answered with a message that does not fit the request.
    #[error("unexpected reply to {request}: {reply}")]
    Unexpected {
        /// The request kind.
        request: &'static str,
        /// The reply kind.
        reply: &'static str,
    },
}

/// A peer's connection to its coordinator.
pub struct Client {
    bus: Bus,
    keys: Keys,
    hello: PeerHello,
    stop: watch::Receiver<bool>,
    _peer_token: Token,
}

impl Client {
    /// Declares the peer's liveliness token and introduces the peer (retrying until the
    /// coordinator answers).
    pub async fn connect(
        bus: Bus,
        keys: Keys,
        hello: PeerHello,
        stop: watch::Receiver<bool>,
    ) -> Result<(Client, Welcome), PeerError> {
        let token = bus.token(&keys.peer_alive(&hello.peer)).await.map_err(PeerError::Bus)?;
        let mut client = Client { bus, keys, hello, stop, _peer_token: token };
        let welcome = client.say_hello().await?;
        Ok((client, welcome))
    }

    /// Says hello again (after a coordinator restart, or when told it forgot us).
    pub async fn say_hello(&mut self) -> Result<Welcome, PeerError> {
        let key = self.keys.hello();
        match self.request(&key, &Message::Hello(self.hello.clone())).await? {
            Message::Welcome(w) => Ok(w),
            other => Err(PeerError::Unexpected { request: "Hello", reply: other.kind() }),
        }
    }

    /// This peer's id.
    pub fn peer(&self) -> Id {
        self.hello.peer
    }

    /// The bus, for transfers.
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// The key expressions of the sweep.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// True once the peer was told to stop.
    pub fn stopping(&self) -> bool {
        *self.stop.borrow()
    }

    /// A receiver that turns true when the peer must stop.
    pub fn stop_signal(&self) -> watch::Receiver<bool> {
        self.stop.clone()
    }

    /// Asks for work. A refusal that says the coordinator does not know this peer (it restarted)
    /// is answered by saying hello again.
    pub async fn next_work(&mut self) -> Result<Work, PeerError> {
        let key = self.keys.work_for(self.hello.role);
        let ask =
            Message::WorkRequest(WorkRequest { peer: self.hello.peer, role: self.hello.role });
        loop {
            match self.request(&key, &ask).await {
                Ok(Message::Work(w)) => return Ok(w),
                Ok(other) => {
                    return Err(PeerError::Unexpected {
                        request: "WorkRequest",
                        reply: other.kind(),
                    });
                }
                Err(PeerError::Refused(reason)) if reason.contains("hello") => {
                    tracing::info!(%reason, "coordinator does not know this peer; saying hello again");
                    self.say_hello().await?;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The next piece of work this peer's role can do: `Idle` replies are waited out, work of
    /// the other role is logged and skipped. `None` once the sweep is finished or the peer is
    /// told to stop.
    pub async fn next_task(&mut self) -> Result<Option<Work>, PeerError> {
        loop {
            if self.stopping() {
                return Ok(None);
            }
            match self.next_work().await {
                Ok(Work::Idle { retry_after_ms }) => {
                    if self.pause(Duration::from_millis(retry_after_ms)).await.is_err() {
                        return Ok(None);
                    }
                }
                Ok(Work::Finished) | Err(PeerError::Stopped) => return Ok(None),
                Ok(work) if fits(self.hello.role, &work) => return Ok(Some(work)),
                Ok(work) => {
                    tracing::warn!(role = ?self.hello.role, work = ?work_kind(&work),
                        "sent work of the other role; skipping it");
                    let _ = self.pause(Duration::from_secs(1)).await;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Delivers a report about an attempt and logs what became of it: a refusal means the
    /// attempt was fenced. A stopping peer gives an unreachable coordinator
    /// [`LAST_REPORT_DEADLINE`], then leaves it to the lease.
    pub async fn deliver(&self, message: &Message) {
        let deadline = if self.stopping() { LAST_REPORT_DEADLINE } else { Duration::MAX };
        match tokio::time::timeout(deadline, self.report(message)).await {
            Ok(Ok(())) => {}
            Ok(Err(PeerError::Refused(reason))) => {
                tracing::warn!(%reason, kind = message.kind(), "report refused (attempt fenced)");
            }
            Ok(Err(e)) => tracing::warn!(error = %e, kind = message.kind(), "report not delivered"),
            Err(_) => tracing::warn!(kind = message.kind(), "report not delivered before shutdown"),
        }
    }

    /// Sends a report about an attempt (finished, failed, evaluated) and waits for its `Ack`.
    pub async fn report(&self, message: &Message) -> Result<(), PeerError> {
        match self.request(&self.keys.report_for(self.hello.role), message).await? {
            Message::Ack => Ok(()),
            other => Err(PeerError::Unexpected { request: message.kind(), reply: other.kind() }),
        }
    }

    /// Publishes progress (no reply: the next one supersedes a lost one).
    pub async fn progress(&self, progress: Progress) {
        let key = self.keys.progress(&progress.attempt);
        if let Err(error) = self.bus.put(&key, &Message::Progress(progress)).await {
            tracing::debug!(%error, "progress not sent");
        }
    }

    /// Runs `work` (a checkpoint's fetch or upload) while renewing the attempt's lease with
    /// `beat` every `period`: moving a big checkpoint over a slow link is work too.
    pub async fn with_heartbeat<F: std::future::Future>(
        &self,
        beat: &Progress,
        period: Duration,
        work: F,
    ) -> F::Output {
        let mut ticks = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
        ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        tokio::pin!(work);
        loop {
            tokio::select! {
                out = &mut work => return out,
                _ = ticks.tick() => self.progress(heartbeat(beat)).await,
            }
        }
    }

    /// Waits `pause`, or less if the peer is told to stop.
    pub async fn pause(&self, pause: Duration) -> Result<(), PeerError> {
        let mut stop = self.stop.clone();
        tokio::select! {
            _ = tokio::time::sleep(pause) => Ok(()),
            _ = stopped(&mut stop) => Err(PeerError::Stopped),
        }
    }

    /// One query, sent again while the coordinator does not answer (it may be restarting).
    async fn request(&self, key: &str, message: &Message) -> Result<Message, PeerError> {
        let mut warned = false;
        loop {
            match self.bus.query(key, message, REQUEST_TIMEOUT).await {
                Ok(reply) => return Ok(reply),
                Err(BusError::Refused { reason, .. }) => return Err(PeerError::Refused(reason)),
                Err(e) if e.is_retryable() => {
                    if !warned {
                        tracing::warn!(%key, error = %e, "coordinator not answering; retrying");
                        warned = true;
                    }
                    // A stopping peer still tries to deliver its last report, for a while.
                    if self.stopping() && message_is_request_for_work(message) {
                        return Err(PeerError::Stopped);
                    }
                    tokio::time::sleep(RETRY_PAUSE).await;
                }
                Err(e) => return Err(PeerError::Bus(e)),
            }
        }
    }
}

/// The report of a failed attempt.
pub fn failed(attempt: Attempt, kind: FailureKind, text: String) -> Message {
    Message::RunFailed(RunFailed { attempt, failure: Failure { kind, text } })
}

/// Whether a peer of `role` can do `work`.
fn fits(role: Role, work: &Work) -> bool {
    matches!((role, work), (Role::Trainer, Work::Train(_)) | (Role::Evaluator, Work::Evaluate(_)))
}

fn work_kind(work: &Work) -> &'static str {
    match work {
        Work::Train(_) => "train",
        Work::Evaluate(_) => "evaluate",
        Work::Idle { .. } => "idle",
        Work::Finished => "finished",
    }
}

fn message_is_request_for_work(message: &Message) -> bool {
    matches!(message, Message::WorkRequest(_) | Message::Hello(_))
}

/// How often a peer renews an attempt's lease while its work thread runs: a third of the lease
/// (at least 100 ms), so two lost heartbeats in a row still leave it alive.
#[must_use]
pub fn heartbeat_period(lease_ms: u64) -> Duration {
    Duration::from_millis((lease_ms / 3).max(100))
}

/// An attempt's progress before its work reports any: `done` of `total`, no loss terms, what its
/// heartbeats say until then.
#[must_use]
pub fn starting_progress(attempt: Attempt, done: u64, total: u64) -> Progress {
    Progress { attempt, done, total, losses: Vec::new(), lr: 0.0, scans_per_s: 0.0 }
}

/// The heartbeat of an attempt: its last progress without loss terms (so nothing is recorded as
/// a curve point), which renews the lease. Sent between steps that take longer than the lease
/// (a slow device, the first step's kernel compilation, a paper-size step on a small node).
#[must_use]
pub fn heartbeat(last: &Progress) -> Progress {
    Progress { losses: Vec::new(), scans_per_s: 0.0, ..last.clone() }
}

/// Resolves once `stop` turns true (or its sender is gone); holds no borrow across awaits, so
/// it can sit in a `select!` of a `Send` future.
pub async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Attempt, LossTerm};

    #[test]
    fn a_heartbeat_renews_every_third_of_the_lease_and_records_no_curve_point() {
        assert_eq!(heartbeat_period(30_000), Duration::from_secs(10));
        assert_eq!(heartbeat_period(150), Duration::from_millis(100), "at least 100 ms");
        let last = Progress {
            attempt: Attempt { work: crate::Id([7; 16]), number: 2 },
            done: 5,
            total: 9,
            losses: vec![LossTerm { name: "wce".into(), value: 1.5 }],
            lr: 0.01,
            scans_per_s: 3.0,
        };
        let beat = heartbeat(&last);
        assert_eq!((beat.attempt, beat.done, beat.total, beat.lr), (last.attempt, 5, 9, 0.01));
        assert!(beat.losses.is_empty() && beat.scans_per_s == 0.0);
    }
}
