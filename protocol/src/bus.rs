//! A thin typed layer over a zenoh [`Session`]: every payload is a [`Message`] in its envelope,
//! and these few primitives are all the rest of the project uses of Zenoh.
//!
//! - [`Bus::put`] publishes with congestion control set to block, since Zenoh's default drops
//!   puts under congestion.
//! - [`Bus::query`] asks one question and waits for the first reply or the timeout; a refusal
//!   ([`Message::Refusal`] or a Zenoh error reply) comes back as data, not as silence.
//! - [`Bus::serve`] answers queries; [`Bus::subscribe`] receives puts. Both drain Zenoh's
//!   receive path into a bounded channel from a callback, so a slow consumer never blocks Zenoh.
//! - [`Bus::token`] and [`Bus::watch`] are liveliness tokens and their subscriber: the crash
//!   detector. A token disappears when its session closes or its link lease expires.

use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::mpsc;
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use crate::codec::{self, DecodeError, PROTOCOL_VERSION};
use crate::message::{Message, Refusal};

/// How a session takes part in the Zenoh network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Talks to other peers directly (the default here).
    Peer,
    /// Talks only through a router or the peer it connects to.
    Client,
    /// Routes for others (what `zenohd` is).
    Router,
}

impl Mode {
    fn as_json(self) -> &'static str {
        match self {
            Mode::Peer => "\"peer\"",
            Mode::Client => "\"client\"",
            Mode::Router => "\"router\"",
        }
    }
}

/// Everything needed to open a session: the mode, endpoints and scouting, or a Zenoh JSON5
/// configuration file (routers, TLS, user/password, access control) with the same settings
/// applied on top where they are given.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BusConfig {
    /// Peer, client or router.
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// UDP multicast scouting; off by default so nothing leaves the configured endpoints.
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 configuration file to start from.
    pub config_file: Option<PathBuf>,
    /// The link lease: how long a silent link lives, and so how long a dead peer's liveliness
    /// tokens survive it. Zenoh's default is 10 s.
    pub lease: Option<Duration>,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            mode: Mode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            config_file: None,
            lease: None,
        }
    }
}

impl BusConfig {
    /// The zenoh configuration this describes.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::Config {
                detail: format!("cannot load Zenoh config {}: {e}", path.display()),
            })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| BusError::Config { detail: format!("{key} = {value}: {e}") })
        };
        // A file's own mode and endpoints win unless these were set explicitly.
        if self.config_file.is_none() || self.mode != Mode::Peer {
            set("mode", self.mode.as_json().to_string())?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if self.config_file.is_none() || self.multicast_scouting {
            set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        }
        if let Some(lease) = self.lease {
            set("transport/link/tx/lease", lease.as_millis().to_string())?;
        }
        Ok(config)
    }
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// What went wrong on the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The configuration could not be built or loaded.
    #[error("bad Zenoh configuration: {detail}")]
    Config {
        /// What and why.
        detail: String,
    },
    /// The session could not be opened (e.g. the listen port is taken).
    #[error("cannot open Zenoh session: {detail}")]
    Open {
        /// Zenoh's description.
        detail: String,
    },
    /// A put, query or declaration failed inside Zenoh.
    #[error("Zenoh {operation} on {key} failed: {detail}")]
    Zenoh {
        /// `put`, `query`, `queryable`, `subscriber`, `token`, `liveliness subscriber`.
        operation: &'static str,
        /// The key expression.
        key: String,
        /// Zenoh's description.
        detail: String,
    },
    /// Nobody answered within the timeout.
    #[error("no reply on {key} within {timeout:?} (is the coordinator running and reachable?)")]
    NoReply {
        /// The key expression.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// The other side turned the request down.
    #[error("request on {key} refused: {reason}")]
    Refused {
        /// The key expression.
        key: String,
        /// The other side's reason.
        reason: String,
    },
    /// The reply was not a valid message.
    #[error("undecodable reply on {key}: {source}")]
    Decode {
        /// The key expression.
        key: String,
        /// Why.
        #[source]
        source: DecodeError,
    },
}

impl BusError {
    /// Whether trying again later may succeed (timeouts and transport faults), as opposed to a
    /// refusal or a bad configuration.
    pub fn is_retryable(&self) -> bool {
        matches!(self, BusError::NoReply { .. } | BusError::Zenoh { .. })
    }
}

/// Queue length between Zenoh's callbacks and our consumers.
const QUEUE: usize = 4096;

/// An open session.
pub struct Bus {
    session: zenoh::Session,
}

impl Bus {
    /// Opens a session.
    pub async fn open(config: &BusConfig) -> Result<Bus, BusError> {
        let session = zenoh::open(config.to_zenoh()?)
            .await
            .map_err(|e| BusError::Open { detail: e.to_string() })?;
        Ok(Bus { session })
    }

    /// The session's Zenoh id, for logs.
    pub fn zid(&self) -> String {
        self.session.zid().to_string()
    }

    /// Publishes a message; blocks under congestion rather than dropping it.
    pub async fn put(&self, key: &str, message: &Message) -> Result<(), BusError> {
        self.session
            .put(key, codec::encode(message))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| zenoh_error("put", key, e))
    }

    /// Sends `message` as a query and returns the first reply.
    ///
    /// A [`Message::Refusal`] reply and a Zenoh error reply both become [`BusError::Refused`].
    pub async fn query(
        &self,
        key: &str,
        message: &Message,
        timeout: Duration,
    ) -> Result<Message, BusError> {
        let replies = self
            .session
            .get(key)
            .payload(codec::encode(message))
            .timeout(timeout)
            .await
            .map_err(|e| zenoh_error("query", key, e))?;
        let Ok(reply) = replies.recv_async().await else {
            return Err(BusError::NoReply { key: key.to_string(), timeout });
        };
        match reply.into_result() {
            Ok(sample) => match codec::decode(&sample.payload().to_bytes()) {
                Ok(Message::Refusal(Refusal { text, .. })) => {
                    Err(BusError::Refused { key: key.to_string(), reason: text })
                }
                Ok(message) => Ok(message),
                Err(source) => Err(BusError::Decode { key: key.to_string(), source }),
            },
            Err(error) => {
                let reason = String::from_utf8_lossy(&error.payload().to_bytes()).into_owned();
                if reason.to_ascii_lowercase().contains("timeout") {
                    Err(BusError::NoReply { key: key.to_string(), timeout })
                } else {
                    Err(BusError::Refused { key: key.to_string(), reason })
                }
            }
        }
    }

    /// Serves queries on `key` (wildcards allowed). Queries whose payload does not decode are
    /// answered with an error reply naming the problem before they reach the consumer.
    pub async fn serve(&self, key: &str) -> Result<Server, BusError> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let owned_key = key.to_string();
        let queryable = self
            .session
            .declare_queryable(key)
            .callback(move |query| {
                let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                match codec::decode(&bytes) {
                    Ok(message) => {
                        if let Err(mpsc::error::TrySendError::Full(request)) =
                            tx.try_send(Request { message, query })
                        {
                            refuse_now(&request.query, "server overloaded, try again later");
                        }
                    }
                    Err(error) => {
                        tracing::warn!(key = %owned_key, %error, "refusing undecodable query");
                        refuse_now(&query, &refusal_text(&error));
                    }
                }
            })
            .await
            .map_err(|e| zenoh_error("queryable", key, e))?;
        Ok(Server { _queryable: queryable, rx })
    }

    /// Receives the messages put on `key` (wildcards allowed), with the key each came on.
    /// Undecodable payloads are logged and skipped.
    pub async fn subscribe(&self, key: &str) -> Result<Inbox, BusError> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let subscriber = self
            .session
            .declare_subscriber(key)
            .callback(move |sample| {
                let key = sample.key_expr().as_str().to_string();
                match codec::decode(&sample.payload().to_bytes()) {
                    Ok(message) => {
                        if tx.try_send((key, message)).is_err() {
                            tracing::warn!("subscriber queue full, dropping a message");
                        }
                    }
                    Err(error) => tracing::warn!(%key, %error, "skipping undecodable message"),
                }
            })
            .await
            .map_err(|e| zenoh_error("subscriber", key, e))?;
        Ok(Inbox { _subscriber: subscriber, rx })
    }

    /// Declares a liveliness token on `key`; it lives until dropped or the session ends.
    pub async fn token(&self, key: &str) -> Result<Token, BusError> {
        let token = self
            .session
            .liveliness()
            .declare_token(key)
            .await
            .map_err(|e| zenoh_error("token", key, e))?;
        Ok(Token { _token: token })
    }

    /// Watches the liveliness tokens matching `key`: those alive now first, then every change.
    pub async fn watch(&self, key: &str) -> Result<Watch, BusError> {
        let (tx, rx) = mpsc::unbounded_channel();
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(key)
            .history(true)
            .callback(move |sample| {
                let key = sample.key_expr().as_str().to_string();
                let event = match sample.kind() {
                    SampleKind::Put => Liveness::Alive(key),
                    SampleKind::Delete => Liveness::Gone(key),
                };
                // The receiver may be gone during shutdown; nothing to do then.
                let _ = tx.send(event);
            })
            .await
            .map_err(|e| zenoh_error("liveliness subscriber", key, e))?;
        Ok(Watch { _subscriber: subscriber, rx })
    }

    /// Closes the session: its tokens vanish at once for everyone watching.
    pub async fn close(self) -> Result<(), BusError> {
        self.session.close().await.map_err(|e| zenoh_error("close", "session", e))
    }
}

fn zenoh_error(operation: &'static str, key: &str, error: zenoh::Error) -> BusError {
    BusError::Zenoh { operation, key: key.to_string(), detail: error.to_string() }
}

fn refusal_text(error: &DecodeError) -> String {
    match error {
        DecodeError::WrongVersion { found } => format!(
            "protocol version mismatch: you sent version {found}, this coordinator speaks version {PROTOCOL_VERSION}; run the same release of `sweep` on every node"
        ),
        other => format!("undecodable request: {other}"),
    }
}

/// Replies with a Zenoh error reply from inside a callback (no async context there).
fn refuse_now(query: &zenoh::query::Query, text: &str) {
    if let Err(error) = query.reply_err(text.to_string()).wait() {
        tracing::warn!(%error, "could not send an error reply");
    }
}

/// A query waiting for its reply.
pub struct Request {
    /// The decoded question.
    pub message: Message,
    query: zenoh::query::Query,
}

impl Request {
    /// The key the query was sent on.
    pub fn key(&self) -> &str {
        self.query.key_expr().as_str()
    }

    /// Answers the query.
    pub async fn reply(self, message: &Message) -> Result<(), BusError> {
        let key = self.query.key_expr().clone();
        self.query
            .reply(key.clone(), codec::encode(message))
            .await
            .map_err(|e| zenoh_error("reply", key.as_str(), e))
    }
}

/// Queries arriving on a served key.
pub struct Server {
    _queryable: zenoh::query::Queryable<()>,
    rx: mpsc::Receiver<Request>,
}

impl Server {
    /// The next query; `None` once the session is closed.
    pub async fn next(&mut self) -> Option<Request> {
        self.rx.recv().await
    }
}

/// Messages arriving on a subscribed key.
pub struct Inbox {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    rx: mpsc::Receiver<(String, Message)>,
}

impl Inbox {
    /// The next message and the key it came on; `None` once the session is closed.
    pub async fn next(&mut self) -> Option<(String, Message)> {
        self.rx.recv().await
    }
}

/// A declared liveliness token; dropping it undeclares it.
pub struct Token {
    _token: zenoh::liveliness::LivelinessToken,
}

/// A change of a watched liveliness token.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// The token exists (already, or newly declared).
    Alive(String),
    /// The token went away: undeclared, its session closed or its link lease expired.
    Gone(String),
}

/// Liveliness changes of watched tokens.
pub struct Watch {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    rx: mpsc::UnboundedReceiver<Liveness>,
}

impl Watch {
    /// The next change; `None` once the session is closed.
    pub async fn next(&mut self) -> Option<Liveness> {
        self.rx.recv().await
    }
}
