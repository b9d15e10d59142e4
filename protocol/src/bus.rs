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

    /// The `access_control` section this configuration resolves to, as Zenoh's canonical JSON:
    /// two configurations grant the same access exactly when these strings are equal.
    pub fn access_control(&self) -> Result<String, BusError> {
        access_control_of(&self.to_zenoh()?)
    }
}

/// The canonical JSON of an `access_control` section given as JSON5 (e.g. the output of
/// [`crate::keys::access_control_json5`]), for comparing it with [`BusConfig::access_control`].
pub fn canonical_access_control(json5: &str) -> Result<String, BusError> {
    let mut config = zenoh::Config::default();
    config
        .insert_json5("access_control", json5)
        .map_err(|e| BusError::Config { detail: format!("access_control: {e}") })?;
    access_control_of(&config)
}

/// Who can reach a session that listens, from its effective configuration: what `sweep run`
/// checks before it serves work (`--insecure` to serve openly anyway).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Exposure {
    /// Listen endpoints other hosts can reach (not on a loopback address).
    pub open_endpoints: Vec<String>,
    /// Whether connecting needs credentials: a user/password dictionary or mutual TLS.
    pub authenticated: bool,
    /// Credentials that still hold the shipped `REPLACE-ME` placeholders, named by where.
    pub placeholders: Vec<String>,
}

/// The text the shipped example credentials start with.
pub const PLACEHOLDER: &str = "REPLACE-ME";

impl BusConfig {
    /// Who can reach this configuration's session; reads a user/password dictionary file to
    /// look for the shipped placeholders.
    pub fn exposure(&self) -> Result<Exposure, BusError> {
        let config = self.to_zenoh()?;
        let get = |key: &str| config.get_json(key).unwrap_or_default();
        let open_endpoints: Vec<String> = json_strings(&get("listen/endpoints"))
            .into_iter()
            .filter(|e| !is_loopback_endpoint(e))
            .collect();
        let dictionary = json_strings(&get("transport/auth/usrpwd/dictionary_file")).pop();
        let mtls = get("transport/link/tls/enable_mtls").trim() == "true";
        let mut placeholders = Vec::new();
        if json_strings(&get("transport/auth/usrpwd/password"))
            .iter()
            .any(|p| p.contains(PLACEHOLDER))
        {
            placeholders.push("transport.auth.usrpwd.password".to_string());
        }
        if let Some(file) = &dictionary {
            let text = std::fs::read_to_string(file).map_err(|e| BusError::Config {
                detail: format!("transport.auth.usrpwd.dictionary_file {file}: {e}"),
            })?;
            for (i, line) in text.lines().enumerate() {
                if line.contains(PLACEHOLDER) {
                    let user = line.split(':').next().unwrap_or("").trim();
                    placeholders.push(format!("{file} line {} (user {user})", i + 1));
                }
            }
        }
        Ok(Exposure { open_endpoints, authenticated: dictionary.is_some() || mtls, placeholders })
    }
}

/// The string literals of a JSON text (endpoints, paths: none of them hold a quote).
fn json_strings(json: &str) -> Vec<String> {
    json.split('"').skip(1).step_by(2).map(str::to_string).collect()
}

/// Whether an endpoint such as `tcp/127.0.0.1:7447` or `tcp/[::1]:7447` listens on loopback
/// only (`localhost` counts; a host name or an unspecified address such as 0.0.0.0 does not).
#[must_use]
pub fn is_loopback_endpoint(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split('#').next().unwrap_or(address);
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn access_control_of(config: &zenoh::Config) -> Result<String, BusError> {
    config
        .get_json("access_control")
        .map_err(|e| BusError::Config { detail: format!("access_control: {e}") })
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

/// How long past a query's own timeout [`Bus::query`] waits before it gives the query up.
const QUERY_GRACE: Duration = Duration::from_secs(1);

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
        // Zenoh ends a query at its timeout; our own bound as well, so that a query whose link
        // died under it can never keep a peer from asking again.
        let Ok(Ok(reply)) = tokio::time::timeout(timeout + QUERY_GRACE, replies.recv_async()).await
        else {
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

#[cfg(test)]
mod tests {
    //! Authentication and access control with real sessions over loopback TCP: what the cluster
    //! setup (`cluster/README.md`) relies on.
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use std::path::Path;

    use super::*;
    use crate::keys::{Keys, access_control_json5};
    use crate::message::{Id, Progress, Role, WorkRequest};

    const SHORT: Duration = Duration::from_millis(1500);

    fn endpoint() -> String {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        format!("tcp/127.0.0.1:{port}")
    }

    /// A fresh folder for config files, removed when dropped.
    struct Dir(PathBuf);

    impl Dir {
        fn new(name: &str) -> Dir {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos();
            let path =
                std::env::temp_dir().join(format!("bus-{name}-{}-{nanos}", std::process::id()));
            std::fs::create_dir_all(&path).unwrap();
            Dir(path)
        }

        fn write(&self, name: &str, text: &str) -> PathBuf {
            let path = self.0.join(name);
            std::fs::write(&path, text).unwrap();
            path
        }
    }

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// A router that admits `trainer-01` and `evaluator-01`, with `access_control` if given.
    async fn router(dir: &Dir, acl: Option<String>) -> (Bus, String) {
        let dictionary =
            dir.write("credentials.txt", "trainer-01:t-secret\nevaluator-01:e-secret\n");
        let acl = acl.map(|a| format!("access_control: {a},")).unwrap_or_default();
        let file = dir.write(
            "router.json5",
            &format!(
                "{{ mode: \"router\", {acl} transport: {{ auth: {{ usrpwd: {{ dictionary_file: {:?} }} }} }} }}",
                dictionary.display().to_string()
            ),
        );
        let endpoint = endpoint();
        let config = BusConfig {
            listen: vec![endpoint.clone()],
            config_file: Some(file),
            ..BusConfig::default()
        };
        (Bus::open(&config).await.unwrap(), endpoint)
    }

    fn login(dir: &Path, name: &str, mode: &str, user: Option<(&str, &str)>) -> PathBuf {
        let auth = match user {
            Some((u, p)) => {
                format!("transport: {{ auth: {{ usrpwd: {{ user: {u:?}, password: {p:?} }} }} }},")
            }
            None => String::new(),
        };
        let path = dir.join(format!("{name}.json5"));
        std::fs::write(&path, format!("{{ mode: {mode:?}, {auth} }}")).unwrap();
        path
    }

    async fn session(file: PathBuf, endpoint: &str) -> Result<Bus, BusError> {
        Bus::open(&BusConfig {
            connect: vec![endpoint.to_string()],
            config_file: Some(file),
            ..BusConfig::default()
        })
        .await
    }

    /// Answers every query on `key` with `Ack`.
    async fn answer_all(bus: &Bus, key: &str) {
        let mut server = bus.serve(key).await.unwrap();
        tokio::spawn(async move {
            while let Some(request) = server.next().await {
                let _ = request.reply(&Message::Ack).await;
            }
        });
    }

    /// The first reply on `key`, asking until one comes (routes take a moment to form).
    async fn first_reply(bus: &Bus, key: &str) -> Message {
        let ask = Message::WorkRequest(WorkRequest { peer: Id([1; 16]), role: Role::Trainer });
        for _ in 0..20 {
            if let Ok(reply) = bus.query(key, &ask, SHORT).await {
                return reply;
            }
        }
        panic!("no reply on {key}");
    }

    async fn no_reply(bus: &Bus, key: &str) -> bool {
        let ask = Message::WorkRequest(WorkRequest { peer: Id([1; 16]), role: Role::Trainer });
        matches!(bus.query(key, &ask, SHORT).await, Err(BusError::NoReply { .. }))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn only_sessions_with_the_right_credentials_reach_a_router_that_requires_them() {
        let dir = Dir::new("auth");
        let (router, endpoint) = router(&dir, None).await;
        let keys = Keys::new("auth-test").unwrap();
        answer_all(&router, &keys.hello()).await;
        answer_all(&router, &keys.work_for(Role::Evaluator)).await;

        let good = login(&dir.0, "good", "client", Some(("trainer-01", "t-secret")));
        let bus = session(good, &endpoint).await.expect("the right credentials open a session");
        assert_eq!(first_reply(&bus, &keys.hello()).await, Message::Ack);
        // Without access control a login reaches every key, the other role's too: what
        // `access_control_confines_each_role_to_its_keys` denies is denied by access control.
        assert_eq!(first_reply(&bus, &keys.work_for(Role::Evaluator)).await, Message::Ack);

        // A client that cannot authenticate cannot open a session at all.
        for (name, user) in [
            ("wrong-password", Some(("trainer-01", "e-secret"))),
            ("unknown-user", Some(("intruder", "t-secret"))),
            ("no-credentials", None),
        ] {
            let file = login(&dir.0, name, "client", user);
            let err =
                session(file, &endpoint).await.err().unwrap_or_else(|| panic!("{name} opened"));
            assert!(matches!(err, BusError::Open { .. }), "{name}: {err}");
        }
        // A peer-mode session opens (peers start alone) but no link to the router forms.
        let file = login(&dir.0, "peer", "peer", Some(("trainer-01", "wrong")));
        let lonely = session(file, &endpoint).await.unwrap();
        assert!(no_reply(&lonely, &keys.hello()).await);
        assert!(no_reply(&lonely, &keys.hello()).await);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn access_control_confines_each_role_to_its_keys() {
        let dir = Dir::new("acl");
        let acl = access_control_json5(&[
            (Role::Trainer, &["trainer-01"]),
            (Role::Evaluator, &["evaluator-01"]),
        ]);
        let (router, endpoint) = router(&dir, Some(acl)).await;
        let keys = Keys::new("acl-test").unwrap();
        for role in [Role::Trainer, Role::Evaluator] {
            answer_all(&router, &keys.work_for(role)).await;
            answer_all(&router, &keys.report_for(role)).await;
        }
        answer_all(&router, &keys.checkpoint_upload()).await;
        let mut progress = router.subscribe(&keys.progress_any()).await.unwrap();

        let file = login(&dir.0, "trainer", "client", Some(("trainer-01", "t-secret")));
        let trainer = session(file, &endpoint).await.unwrap();
        let file = login(&dir.0, "evaluator", "client", Some(("evaluator-01", "e-secret")));
        let evaluator = session(file, &endpoint).await.unwrap();

        // Each role reaches its own keys…
        for key in
            [keys.work_for(Role::Trainer), keys.report_for(Role::Trainer), keys.checkpoint_upload()]
        {
            assert_eq!(first_reply(&trainer, &key).await, Message::Ack, "{key}");
        }
        for key in [keys.work_for(Role::Evaluator), keys.report_for(Role::Evaluator)] {
            assert_eq!(first_reply(&evaluator, &key).await, Message::Ack, "{key}");
        }
        // …and never the other role's: the router drops the query unanswered.
        for key in
            [keys.work_for(Role::Trainer), keys.report_for(Role::Trainer), keys.checkpoint_upload()]
        {
            assert!(no_reply(&evaluator, &key).await, "an evaluator reached {key}");
        }
        for key in [keys.work_for(Role::Evaluator), keys.report_for(Role::Evaluator)] {
            assert!(no_reply(&trainer, &key).await, "a trainer reached {key}");
        }
        // Nor keys outside the layout.
        assert!(no_reply(&trainer, &format!("{}/other", keys.root())).await);

        // Progress puts of an allowed role arrive.
        let attempt = crate::message::Attempt { work: Id([2; 16]), number: 1 };
        let p =
            Progress { attempt, done: 1, total: 2, losses: Vec::new(), lr: 0.0, scans_per_s: 0.0 };
        let arrived = async {
            loop {
                trainer.put(&keys.progress(&attempt), &Message::Progress(p.clone())).await.unwrap();
                if let Ok(Some((_, m))) = tokio::time::timeout(SHORT, progress.next()).await {
                    return m;
                }
            }
        };
        let m =
            tokio::time::timeout(Duration::from_secs(20), arrived).await.expect("progress arrived");
        assert_eq!(m, Message::Progress(p));
    }

    /// Runs openssl in `dir`; false when there is no openssl to run.
    fn openssl(dir: &Path, args: &[&str]) -> bool {
        match std::process::Command::new("openssl").args(args).current_dir(dir).output() {
            Ok(out) => {
                assert!(
                    out.status.success(),
                    "openssl {args:?}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                true
            }
            Err(_) => false,
        }
    }

    /// A CA, and a certificate it signs for `name` (server: a DNS name for `localhost`).
    fn certificates(dir: &Path, ca: &str, leaves: &[(&str, bool)]) -> bool {
        let ca_key = format!("{ca}.key");
        let ca_pem = format!("{ca}.pem");
        let subject = format!("/CN={ca}");
        if !openssl(
            dir,
            &[
                "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", &subject,
                "-keyout", &ca_key, "-out", &ca_pem,
            ],
        ) {
            return false;
        }
        for (name, server) in leaves {
            let ext = format!("{name}.ext");
            let text = if *server {
                "basicConstraints=CA:FALSE\nsubjectAltName=DNS:localhost\nextendedKeyUsage=serverAuth\n"
            } else {
                "basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\n"
            };
            std::fs::write(dir.join(&ext), text).unwrap();
            let (key, csr, pem) =
                (format!("{name}.key"), format!("{name}.csr"), format!("{name}.pem"));
            let subject = format!("/CN={name}");
            openssl(
                dir,
                &[
                    "req", "-newkey", "rsa:2048", "-nodes", "-subj", &subject, "-keyout", &key,
                    "-out", &csr,
                ],
            );
            openssl(
                dir,
                &[
                    "x509",
                    "-req",
                    "-in",
                    &csr,
                    "-CA",
                    &ca_pem,
                    "-CAkey",
                    &ca_key,
                    "-CAcreateserial",
                    "-days",
                    "2",
                    "-extfile",
                    &ext,
                    "-out",
                    &pem,
                ],
            );
        }
        true
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn mutual_tls_admits_only_clients_with_a_certificate_of_the_cluster_ca() {
        let dir = Dir::new("mtls");
        let ok = certificates(&dir.0, "ca", &[("coordinator", true), ("trainer-01", false)])
            && certificates(&dir.0, "rogue-ca", &[("rogue", false)]);
        if !ok {
            eprintln!("skipped: no openssl to make certificates with");
            return;
        }
        let p = |name: &str| dir.0.join(name).display().to_string();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let router_file = dir.write(
            "router.json5",
            &format!(
                "{{ mode: \"router\", transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, listen_certificate: {:?}, listen_private_key: {:?}, enable_mtls: true }} }} }} }}",
                p("ca.pem"), p("coordinator.pem"), p("coordinator.key")
            ),
        );
        let router = Bus::open(&BusConfig {
            listen: vec![format!("tls/127.0.0.1:{port}")],
            config_file: Some(router_file),
            ..BusConfig::default()
        })
        .await
        .unwrap();
        let keys = Keys::new("tls-test").unwrap();
        answer_all(&router, &keys.hello()).await;
        // The server certificate names `localhost`, and the client checks that name.
        let endpoint = format!("tls/localhost:{port}");
        let client = |name: &str, cert: Option<(&str, &str)>| {
            let own = cert
                .map(|(c, k)| {
                    format!("connect_certificate: {:?}, connect_private_key: {:?},", p(c), p(k))
                })
                .unwrap_or_default();
            dir.write(
                &format!("{name}.json5"),
                &format!(
                    "{{ mode: \"client\", transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, {own} enable_mtls: true }} }} }} }}",
                    p("ca.pem")
                ),
            )
        };
        let good = client("good", Some(("trainer-01.pem", "trainer-01.key")));
        let bus = session(good, &endpoint).await.expect("a certificate of the cluster CA logs in");
        assert_eq!(first_reply(&bus, &keys.hello()).await, Message::Ack);
        for (name, cert) in [("no-cert", None), ("rogue", Some(("rogue.pem", "rogue.key")))] {
            let file = client(name, cert);
            let err =
                session(file, &endpoint).await.err().unwrap_or_else(|| panic!("{name} opened"));
            assert!(matches!(err, BusError::Open { .. }), "{name}: {err}");
        }
    }

    #[test]
    fn loopback_endpoints_are_told_from_reachable_ones() {
        for e in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "udp/127.0.0.2:1"] {
            assert!(super::is_loopback_endpoint(e), "{e}");
        }
        for e in ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.0.0.5:7447", "tcp/head-node:7447"] {
            assert!(!super::is_loopback_endpoint(e), "{e}");
        }
    }
}
