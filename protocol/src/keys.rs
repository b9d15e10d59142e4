//! Key expressions: every key lives under `dglss/v1/<namespace>/`, so concurrent sweeps on one
//! Zenoh network never see each other's traffic, and a later key layout can live beside this one.
//!
//! | key | primitive | who serves it |
//! |---|---|---|
//! | `…/hello` | query | coordinator |
//! | `…/work` | query | coordinator |
//! | `…/report` | query (finished, failed, results) | coordinator |
//! | `…/ckpt/upload` | query, one per chunk | coordinator |
//! | `…/ckpt/fetch/<sha256>` | query, one per chunk | coordinator |
//! | `…/progress/<work>/<attempt>` | put | peers |
//! | `…/alive/peer/<peer>` | liveliness token | peers |
//! | `…/alive/attempt/<work>/<attempt>` | liveliness token | peers |

use crate::message::{Attempt, Id, Sha256};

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

    /// `dglss/v1/<namespace>`.
    pub fn root(&self) -> &str {
        &self.root
    }

    /// Peers introduce themselves here.
    pub fn hello(&self) -> String {
        format!("{}/hello", self.root)
    }

    /// Idle peers ask for work here.
    pub fn work(&self) -> String {
        format!("{}/work", self.root)
    }

    /// Peers report finished and failed attempts and evaluation results here.
    pub fn report(&self) -> String {
        format!("{}/report", self.root)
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

    /// The liveliness token of one attempt: while it exists, the attempt's lease holds.
    pub fn attempt_alive(&self, attempt: &Attempt) -> String {
        format!("{}/alive/attempt/{}/{}", self.root, attempt.work, attempt.number)
    }

    /// Every attempt's liveliness token.
    pub fn attempt_alive_any(&self) -> String {
        format!("{}/alive/attempt/*/*", self.root)
    }

    /// The attempt named by an attempt liveliness key or a progress key of this namespace.
    pub fn parse_attempt(&self, key: &str) -> Option<Attempt> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        let rest =
            rest.strip_prefix("alive/attempt/").or_else(|| rest.strip_prefix("progress/"))?;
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
            keys.attempt_alive(&attempt),
            "dglss/v1/ablation-2/alive/attempt/abababab-abab-abab-abab-abababababab/3"
        );
        assert_eq!(keys.parse_attempt(&keys.attempt_alive(&attempt)), Some(attempt));
        assert_eq!(keys.parse_attempt(&keys.progress(&attempt)), Some(attempt));
        let peer = Id([5; 16]);
        assert_eq!(keys.parse_peer(&keys.peer_alive(&peer)), Some(peer));
        let hash = Sha256([0x5a; 32]);
        assert_eq!(keys.parse_checkpoint_fetch(&keys.checkpoint_fetch(&hash)), Some(hash));
    }

    #[test]
    fn other_namespaces_and_garbage_do_not_parse() {
        let keys = Keys::new("a").unwrap();
        let other = Keys::new("ab").unwrap();
        let attempt = Attempt { work: Id([1; 16]), number: 1 };
        assert_eq!(keys.parse_attempt(&other.attempt_alive(&attempt)), None);
        assert_eq!(keys.parse_attempt("dglss/v1/a/alive/attempt/not-a-uuid/1"), None);
        assert_eq!(keys.parse_attempt("dglss/v1/a/alive/attempt/x"), None);
        assert_eq!(keys.parse_checkpoint_fetch("dglss/v1/a/ckpt/fetch/zz"), None);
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
