//! Key expressions: every key lives under `dglss/v1/<namespace>/`, so concurrent sweeps on one
//! Zenoh network never see each other's traffic, and a later key layout can live beside this one.
//!
//! | key | primitive | who serves it |
//! |---|---|---|
//! | `…/hello` | query | coordinator |
//! | `…/work/<role>` | query | coordinator |
//! | `…/report/<role>` | query (finished, failed, results) | coordinator |
//! | `…/ckpt/upload` | query, one per chunk | coordinator |
//! | `…/ckpt/fetch/<sha256>` | query, one per chunk | coordinator |
//! | `…/progress/<work>/<attempt>` | put | peers |
//! | `…/alive/peer/<peer>` | liveliness token (stands for all the peer's attempts) | peers |
//!
//! `<role>` is `trainer` or `evaluator`: work and reports travel on keys of the sender's role, so
//! Zenoh access control can bind each role's identities to its own keys ([`Keys::grants`] lists
//! them, [`access_control_json5`] writes them as a Zenoh `access_control` section) and the
//! coordinator checks that what arrives on a role's key is that role's business.

use crate::message::{Attempt, Id, Role, Sha256};

/// The versioned prefix of the key layout (independent of the message version, which every
/// message carries, so that a peer of another version gets a clear refusal instead of silence).
pub const PREFIX: &str = "dglss/v1";

/// A namespace that is not a valid single key chunk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "invalid sweep namespace {namespace:?}: use 1 to 64 characters from A-Z a-z 0-9 - _ . (it becomes one chunk of every key expression)"
)]
pub struct KeyError {
    /// The rejected namespace.
    pub namespace: String,
}

/// The keys of one sweep namespace.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Keys {
    root: String,
}

impl Keys {
    /// The keys of `namespace`, which must be a plain chunk: no `/`, no wildcards, no `$`.
    pub fn new(namespace: &str) -> Result<Keys, KeyError> {
        let ok = !namespace.is_empty()
            && namespace.len() <= 64
            && namespace
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
        if !ok {
            return Err(KeyError { namespace: namespace.to_string() });
        }
        Ok(Keys { root: format!("{PREFIX}/{namespace}") })
    }

    /// The keys of every namespace at once (`dglss/v1/*/…`): what access control rules are
    /// written with, so one cluster configuration serves every sweep. Not for sessions to use.
    pub fn any_namespace() -> Keys {
        Keys { root: format!("{PREFIX}/*") }
    }

    /// `dglss/v1/<namespace>`.
    pub fn root(&self) -> &str {
        &self.root
    }

    /// Peers introduce themselves here.
    pub fn hello(&self) -> String {
        format!("{}/hello", self.root)
    }

    /// The parent of the role work keys ([`Keys::work_for`]). Nothing serves it: peers ask on
    /// their role's key.
    pub fn work(&self) -> String {
        format!("{}/work", self.root)
    }

    /// Idle peers of `role` ask for work here.
    pub fn work_for(&self, role: Role) -> String {
        format!("{}/work/{}", self.root, role_chunk(role))
    }

    /// The parent of the role report keys ([`Keys::report_for`]). Nothing serves it.
    pub fn report(&self) -> String {
        format!("{}/report", self.root)
    }

    /// Peers of `role` report finished and failed attempts and evaluation results here.
    pub fn report_for(&self, role: Role) -> String {
        format!("{}/report/{}", self.root, role_chunk(role))
    }

    /// Trainers upload checkpoint chunks here.
    pub fn checkpoint_upload(&self) -> String {
        format!("{}/ckpt/upload", self.root)
    }

    /// Evaluators fetch the chunks of checkpoint `hash` here.
    pub fn checkpoint_fetch(&self, hash: &Sha256) -> String {
        format!("{}/ckpt/fetch/{}", self.root, hash.hex())
    }

    /// Every checkpoint fetch key (what the coordinator serves).
    pub fn checkpoint_fetch_any(&self) -> String {
        format!("{}/ckpt/fetch/*", self.root)
    }

    /// The progress stream of one attempt.
    pub fn progress(&self, attempt: &Attempt) -> String {
        format!("{}/progress/{}/{}", self.root, attempt.work, attempt.number)
    }

    /// Every progress stream of the namespace.
    pub fn progress_any(&self) -> String {
        format!("{}/progress/*/*", self.root)
    }

    /// The liveliness token of a peer process.
    pub fn peer_alive(&self, peer: &Id) -> String {
        format!("{}/alive/peer/{peer}", self.root)
    }

    /// Every peer's liveliness token.
    pub fn peer_alive_any(&self) -> String {
        format!("{}/alive/peer/*", self.root)
    }

    /// The attempt named by a progress key of this namespace.
    pub fn parse_attempt(&self, key: &str) -> Option<Attempt> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix("/progress/")?;
        let (work, number) = rest.split_once('/')?;
        Some(Attempt { work: work.parse().ok()?, number: number.parse().ok()? })
    }

    /// The peer named by a peer liveliness key of this namespace.
    pub fn parse_peer(&self, key: &str) -> Option<Id> {
        key.strip_prefix(&self.root)?.strip_prefix("/alive/peer/")?.parse().ok()
    }

    /// The checkpoint named by a fetch key of this namespace.
    pub fn parse_checkpoint_fetch(&self, key: &str) -> Option<Sha256> {
        Sha256::from_hex(key.strip_prefix(&self.root)?.strip_prefix("/ckpt/fetch/")?)
    }

    /// What a session of `role` must be allowed to do on a coordinator that enforces access
    /// control, as seen from the coordinator: what it may send (ingress) and what the
    /// coordinator may send it (egress). Everything else is denied, so a role's identity can
    /// neither use another role's keys nor serve or subscribe to anything.
    pub fn grants(&self, role: Role) -> Vec<Grant> {
        let mut requests = vec![self.hello(), self.work_for(role), self.report_for(role)];
        if role == Role::Trainer {
            requests.push(self.checkpoint_upload());
        }
        // Trainers fetch too: to resume an earlier attempt's checkpoint.
        requests.push(self.checkpoint_fetch_any());
        let tokens = vec![self.peer_alive_any()];
        let progress = vec![self.progress_any()];
        let grant = |flow, messages: &[AclMessage], keys: &[String]| Grant {
            flow,
            messages: messages.to_vec(),
            keys: keys.to_vec(),
        };
        vec![
            grant(Flow::Ingress, &[AclMessage::Query], &requests),
            grant(Flow::Egress, &[AclMessage::Reply, AclMessage::DeclareQueryable], &requests),
            grant(Flow::Ingress, &[AclMessage::Put], &progress),
            grant(Flow::Egress, &[AclMessage::DeclareSubscriber], &progress),
            grant(Flow::Ingress, &[AclMessage::LivelinessToken], &tokens),
            grant(Flow::Egress, &[AclMessage::DeclareLivelinessSubscriber], &tokens),
        ]
    }
}

/// The key chunk of a role.
fn role_chunk(role: Role) -> &'static str {
    match role {
        Role::Trainer => "trainer",
        Role::Evaluator => "evaluator",
    }
}

/// A direction of traffic on a coordinator's link to a peer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// From the peer to the coordinator.
    Ingress,
    /// From the coordinator to the peer.
    Egress,
}

impl Flow {
    /// Zenoh's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Flow::Ingress => "ingress",
            Flow::Egress => "egress",
        }
    }
}

/// A Zenoh message kind that access control rules name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AclMessage {
    /// A query.
    Query,
    /// A reply to a query.
    Reply,
    /// A put.
    Put,
    /// The declaration of a queryable.
    DeclareQueryable,
    /// The declaration of a subscriber.
    DeclareSubscriber,
    /// A liveliness token.
    LivelinessToken,
    /// A liveliness subscriber.
    DeclareLivelinessSubscriber,
}

impl AclMessage {
    /// Zenoh's spelling.
    pub fn name(self) -> &'static str {
        match self {
            AclMessage::Query => "query",
            AclMessage::Reply => "reply",
            AclMessage::Put => "put",
            AclMessage::DeclareQueryable => "declare_queryable",
            AclMessage::DeclareSubscriber => "declare_subscriber",
            AclMessage::LivelinessToken => "liveliness_token",
            AclMessage::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
        }
    }
}

/// Messages of some kinds, in one direction, allowed on some key expressions.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grant {
    /// The direction.
    pub flow: Flow,
    /// The message kinds.
    pub messages: Vec<AclMessage>,
    /// The key expressions.
    pub keys: Vec<String>,
}

/// The Zenoh `access_control` section (JSON5) of a coordinator whose peers log in with the
/// given usernames, per role: default deny, and each role's [`Keys::grants`] on every
/// namespace. The coordinator's own session is not subject to it (Zenoh checks links only).
pub fn access_control_json5(identities: &[(Role, &[&str])]) -> String {
    let quoted = |items: &mut dyn Iterator<Item = &str>| {
        items.map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ")
    };
    let keys = Keys::any_namespace();
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (role, users) in identities {
        let name = role_chunk(*role);
        let mut ids = Vec::new();
        for (i, g) in keys.grants(*role).iter().enumerate() {
            let id = format!("{name}-{i}");
            rules.push(format!(
                "      {{ id: {id:?}, permission: \"allow\", flows: [{:?}], messages: [{}], key_exprs: [{}] }},",
                g.flow.name(),
                quoted(&mut g.messages.iter().map(|m| m.name())),
                quoted(&mut g.keys.iter().map(String::as_str)),
            ));
            ids.push(id);
        }
        subjects.push(format!(
            "      {{ id: {name:?}, usernames: [{}] }},",
            quoted(&mut users.iter().copied())
        ));
        policies.push(format!(
            "      {{ id: {name:?}, subjects: [{name:?}], rules: [{}] }},",
            quoted(&mut ids.iter().map(String::as_str))
        ));
    }
    format!(
        "{{\n    enabled: true,\n    default_permission: \"deny\",\n    rules: [\n{}\n    ],\n    subjects: [\n{}\n    ],\n    policies: [\n{}\n    ],\n  }}",
        rules.join("\n"),
        subjects.join("\n"),
        policies.join("\n")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_under_the_versioned_prefix_and_namespace() {
        let keys = Keys::new("ablation-2").unwrap();
        assert_eq!(keys.work(), "dglss/v1/ablation-2/work");
        let attempt = Attempt { work: Id([0xab; 16]), number: 3 };
        assert_eq!(
            keys.progress(&attempt),
            "dglss/v1/ablation-2/progress/abababab-abab-abab-abab-abababababab/3"
        );
        assert_eq!(keys.parse_attempt(&keys.progress(&attempt)), Some(attempt));
        let peer = Id([5; 16]);
        assert_eq!(
            keys.peer_alive(&peer),
            "dglss/v1/ablation-2/alive/peer/05050505-0505-0505-0505-050505050505"
        );
        assert_eq!(keys.parse_peer(&keys.peer_alive(&peer)), Some(peer));
        let hash = Sha256([0x5a; 32]);
        assert_eq!(keys.parse_checkpoint_fetch(&keys.checkpoint_fetch(&hash)), Some(hash));
    }

    #[test]
    fn other_namespaces_and_garbage_do_not_parse() {
        let keys = Keys::new("a").unwrap();
        let other = Keys::new("ab").unwrap();
        let attempt = Attempt { work: Id([1; 16]), number: 1 };
        assert_eq!(keys.parse_attempt(&other.progress(&attempt)), None);
        assert_eq!(keys.parse_attempt("dglss/v1/a/progress/not-a-uuid/1"), None);
        assert_eq!(keys.parse_attempt("dglss/v1/a/progress/x"), None);
        // The retired per-attempt liveliness keys name no attempt.
        let old = format!("dglss/v1/a/alive/attempt/{}/1", attempt.work);
        assert_eq!(keys.parse_attempt(&old), None);
        assert_eq!(keys.parse_peer(&other.peer_alive(&Id([2; 16]))), None);
        assert_eq!(keys.parse_checkpoint_fetch("dglss/v1/a/ckpt/fetch/zz"), None);
    }

    #[test]
    fn work_and_reports_travel_on_keys_of_the_senders_role() {
        let keys = Keys::new("ns").unwrap();
        assert_eq!(keys.work_for(Role::Trainer), "dglss/v1/ns/work/trainer");
        assert_eq!(keys.work_for(Role::Evaluator), "dglss/v1/ns/work/evaluator");
        assert_eq!(keys.report_for(Role::Trainer), "dglss/v1/ns/report/trainer");
        assert_eq!(keys.report_for(Role::Evaluator), "dglss/v1/ns/report/evaluator");
        assert_eq!(Keys::any_namespace().work_for(Role::Trainer), "dglss/v1/*/work/trainer");
    }

    #[test]
    fn only_trainers_may_upload_and_each_role_asks_only_on_its_own_keys() {
        let keys = Keys::new("ns").unwrap();
        let queries = |role| {
            keys.grants(role)
                .into_iter()
                .find(|g| g.flow == Flow::Ingress && g.messages == [AclMessage::Query])
                .map(|g| g.keys)
                .unwrap()
        };
        let t = queries(Role::Trainer);
        let e = queries(Role::Evaluator);
        assert!(t.contains(&keys.checkpoint_upload()) && !e.contains(&keys.checkpoint_upload()));
        assert!(
            t.contains(&keys.checkpoint_fetch_any()) && e.contains(&keys.checkpoint_fetch_any())
        );
        assert!(
            t.contains(&keys.work_for(Role::Trainer))
                && !t.contains(&keys.work_for(Role::Evaluator))
        );
        assert!(
            e.contains(&keys.report_for(Role::Evaluator))
                && !e.contains(&keys.report_for(Role::Trainer))
        );
        // Peers only ask, publish progress and hold tokens: nothing lets them serve or subscribe.
        for role in [Role::Trainer, Role::Evaluator] {
            // The peer's own token stands for all its attempts: no other token is granted.
            let tokens = keys
                .grants(role)
                .into_iter()
                .find(|g| g.flow == Flow::Ingress && g.messages == [AclMessage::LivelinessToken])
                .map(|g| g.keys)
                .unwrap();
            assert_eq!(tokens, [keys.peer_alive_any()], "{role:?}");
            for g in keys.grants(role) {
                if g.flow == Flow::Ingress {
                    assert!(
                        !g.messages.iter().any(|m| matches!(
                            m,
                            AclMessage::Reply
                                | AclMessage::DeclareQueryable
                                | AclMessage::DeclareSubscriber
                                | AclMessage::DeclareLivelinessSubscriber
                        )),
                        "{role:?}: {g:?}"
                    );
                }
            }
        }
    }

    #[cfg(feature = "bus")]
    fn cluster_file(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../cluster").join(name)
    }

    #[cfg(feature = "bus")]
    /// The usernames of the shipped example, by role.
    const SHIPPED: &[(Role, &[&str])] =
        &[(Role::Trainer, &["trainer-01", "trainer-02"]), (Role::Evaluator, &["evaluator-01"])];

    #[cfg(feature = "bus")]
    #[test]
    fn the_shipped_coordinator_config_grants_exactly_the_role_keys() {
        let expected = access_control_json5(SHIPPED);
        let config = crate::BusConfig {
            config_file: Some(cluster_file("coordinator.json5")),
            ..crate::BusConfig::default()
        };
        let shipped = config.access_control().unwrap();
        assert!(
            shipped == crate::bus::canonical_access_control(&expected).unwrap(),
            "cluster/coordinator.json5's access_control differs from Keys::grants; it should be:\n  access_control: {expected},"
        );
    }

    #[cfg(feature = "bus")]
    #[test]
    fn every_shipped_peer_config_logs_in_with_a_known_user_of_its_role() {
        let dictionary = std::fs::read_to_string(cluster_file("credentials.txt")).unwrap();
        let known: Vec<(&str, &str)> =
            dictionary.lines().filter_map(|l| l.trim().split_once(':')).collect();
        for (file, role) in [
            ("trainer-01.json5", Role::Trainer),
            ("trainer-02.json5", Role::Trainer),
            ("evaluator-01.json5", Role::Evaluator),
        ] {
            let config = zenoh::Config::from_file(cluster_file(file)).unwrap();
            let get = |key: &str| config.get_json(key).unwrap().trim_matches('"').to_string();
            let (user, password) =
                (get("transport/auth/usrpwd/user"), get("transport/auth/usrpwd/password"));
            assert!(
                known.contains(&(user.as_str(), password.as_str())),
                "{file}: {user} not in credentials.txt"
            );
            let users = SHIPPED.iter().find(|(r, _)| *r == role).map(|(_, u)| *u).unwrap();
            assert!(users.contains(&user.as_str()), "{file}: {user} is not a {role:?} identity");
            assert_eq!(
                get("mode"),
                "client",
                "{file}: peers are clients of the coordinator's router"
            );
        }
    }

    #[test]
    fn namespaces_that_would_break_key_expressions_are_refused() {
        for bad in ["", "a/b", "*", "a**", "$x", "a b", "ü", &"x".repeat(65)] {
            let err = Keys::new(bad).unwrap_err();
            assert!(err.to_string().contains("invalid sweep namespace"), "{bad}");
        }
        for good in ["ablation", "run.1", "A_b-c"] {
            assert!(Keys::new(good).is_ok(), "{good}");
        }
    }
}
