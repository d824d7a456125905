//! Signed acknowledgements (issue 14, item 1): the topside signs each `AlertAck` for a named
//! supervisor with the robot's shared key, and the robot's monitor accepts only acks that are
//! signed with that key, fresh, and not seen before.
//!
//! HMAC-SHA256 (the `hmac` and `sha2` crates), not a signature scheme of our own. A shared key
//! rather than an ed25519 key pair because each robot has its own key: the robot that could
//! forge with it can only silence its own alarm, which it can do anyway; HMAC needs no new
//! dependency; and one key file format serves both ends. Zenoh's own access control decides
//! who may publish on `diverwatch/<robot>/ack` at all; this decides which acks a monitor obeys,
//! end to end, whatever routed them.
//!
//! The MAC covers [`canonical`]: robot, track, kind, `by`, issue time and nonce, each
//! length-prefixed, after a version tag. The issue time is `header.capture_ns` as the topside
//! stamps it: the newest capture time it has from the robot, so freshness is judged on the
//! robot's own clock (live or replayed), with no clock shared between boat and robot.
//!
//! The key file (TOML, `deploy/ack-keys.example.toml`):
//!
//! ```toml
//! [robots.auv1]
//! key = "<64 hex digits: 32 random bytes>"
//! ```

use diverwatch_proto::{AckSignature, AlertAck, AlertKind};
use hmac::{Hmac, Mac};
use serde::Deserialize;
use sha2::Sha256;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;
use thiserror::Error;

/// Tag of the canonical encoding: a new encoding gets a new tag, so a MAC of one can never be
/// taken for a MAC of another.
pub const SCHEME: &str = "diverwatch-ack-hmac-sha256-v1";
/// Bytes of a nonce.
pub const NONCE_LEN: usize = 16;
/// Shortest key accepted: the MAC's own size.
pub const MIN_KEY_LEN: usize = 32;
/// Longest key accepted (longer keys are hashed down by HMAC and add nothing).
pub const MAX_KEY_LEN: usize = 64;

type HmacSha256 = Hmac<Sha256>;

/// One robot's shared key. Its `Debug` never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct AckKey(Vec<u8>);

impl fmt::Debug for AckKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "AckKey({} bytes)", self.0.len())
    }
}

impl AckKey {
    /// A key from its hex form: 64 to 128 hex digits, nothing else (no spaces).
    pub fn from_hex(text: &str) -> Result<AckKey, AckKeyError> {
        let bytes = hex::decode(text).map_err(|_| AckKeyError::NotHex)?;
        if !(MIN_KEY_LEN..=MAX_KEY_LEN).contains(&bytes.len()) {
            return Err(AckKeyError::Length(bytes.len()));
        }
        if bytes.iter().all(|&b| b == bytes[0]) {
            return Err(AckKeyError::Constant);
        }
        Ok(AckKey(bytes))
    }

    fn mac(&self) -> HmacSha256 {
        // HMAC takes a key of any length: this cannot fail, and the key's length is checked
        // when it is read.
        HmacSha256::new_from_slice(&self.0).unwrap_or_else(|_| unreachable!("HMAC accepts keys of any length"))
    }
}

/// What is wrong with a key or a key file.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum AckKeyError {
    #[error("a key must be hex digits only (no spaces, no prefix)")]
    NotHex,
    #[error("a key must be {MIN_KEY_LEN} to {MAX_KEY_LEN} bytes (twice as many hex digits), not {0} bytes")]
    Length(usize),
    #[error("a key of one repeated byte is not a key: generate one with `openssl rand -hex 32`")]
    Constant,
}

/// Errors reading a key file; each names the file or the robot.
#[derive(Debug, Error)]
pub enum AckKeysError {
    #[error("acknowledgement keys {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("acknowledgement keys {path}: readable by others (mode {mode:o}): run `chmod 600 {path}`")]
    Permissions { path: String, mode: u32 },
    #[error("acknowledgement keys: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("acknowledgement keys: robot `{robot}`: {source}")]
    Key { robot: String, source: AckKeyError },
    #[error("acknowledgement keys: robot name `{0}` is not a key-expression chunk (empty, or has one of `/*$?#` or a space)")]
    RobotName(String),
    #[error("acknowledgement keys: no robot listed under [robots]")]
    Empty,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeyFile {
    robots: BTreeMap<String, RobotEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotEntry {
    /// The shared key, hex.
    key: String,
}

/// Every robot's key: the topside holds all of them, a robot only its own.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AckKeys {
    keys: BTreeMap<String, AckKey>,
}

impl AckKeys {
    /// The keys of a key file's text.
    pub fn from_toml(text: &str) -> Result<AckKeys, AckKeysError> {
        let file: KeyFile = toml::from_str(text)?;
        if file.robots.is_empty() {
            return Err(AckKeysError::Empty);
        }
        let mut keys = BTreeMap::new();
        for (robot, entry) in file.robots {
            if robot.is_empty() || robot.chars().any(|c| "/*$?#".contains(c) || c.is_whitespace()) {
                return Err(AckKeysError::RobotName(robot));
            }
            let key = AckKey::from_hex(&entry.key).map_err(|source| AckKeysError::Key { robot: robot.clone(), source })?;
            keys.insert(robot, key);
        }
        Ok(AckKeys { keys })
    }

    /// Reads a key file. On Unix it must not be readable or writable by group or others (as
    /// ssh insists for its keys): a key anyone on the host can read silences alarms.
    pub fn load(path: &Path) -> Result<AckKeys, AckKeysError> {
        let shown = path.display().to_string();
        let meta = std::fs::metadata(path).map_err(|source| AckKeysError::Read { path: shown.clone(), source })?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                return Err(AckKeysError::Permissions { path: shown, mode });
            }
        }
        #[cfg(not(unix))]
        let _ = meta;
        let text = std::fs::read_to_string(path).map_err(|source| AckKeysError::Read { path: shown, source })?;
        AckKeys::from_toml(&text)
    }

    /// One robot's key.
    pub fn get(&self, robot: &str) -> Option<&AckKey> {
        self.keys.get(robot)
    }

    /// The robots with a key.
    pub fn robots(&self) -> impl Iterator<Item = &str> {
        self.keys.keys().map(String::as_str)
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

fn push_str(out: &mut Vec<u8>, s: &str) {
    // Names are far below 4 GiB; a longer one saturates, and its bytes still follow.
    out.extend_from_slice(&u32::try_from(s.len()).unwrap_or(u32::MAX).to_be_bytes());
    out.extend_from_slice(s.as_bytes());
}

/// The wire names of the kinds, fixed here: renaming a variant must not change what was signed.
fn kind_name(kind: AlertKind) -> &'static str {
    match kind {
        AlertKind::Stopped => "stopped",
        AlertKind::NeverSwimming => "never_swimming",
        AlertKind::Lost => "lost",
        AlertKind::PipelineStale => "pipeline_stale",
    }
}

/// The bytes the MAC covers: tag, robot, track, kind (0 for every kind, or 1 and its name),
/// `by`, issue time, nonce. Every variable-length field is length-prefixed, so no two
/// acknowledgements share an encoding.
pub fn canonical(robot: &str, track_id: u32, kind: Option<AlertKind>, by: &str, issued_ns: i64, nonce: &[u8; NONCE_LEN]) -> Vec<u8> {
    let mut out = Vec::with_capacity(SCHEME.len() + robot.len() + by.len() + 64);
    push_str(&mut out, SCHEME);
    push_str(&mut out, robot);
    out.extend_from_slice(&track_id.to_be_bytes());
    match kind {
        None => out.push(0),
        Some(k) => {
            out.push(1);
            push_str(&mut out, kind_name(k));
        }
    }
    push_str(&mut out, by);
    out.extend_from_slice(&issued_ns.to_be_bytes());
    out.extend_from_slice(nonce);
    out
}

fn canonical_of(ack: &AlertAck, nonce: &[u8; NONCE_LEN]) -> Vec<u8> {
    canonical(&ack.header.robot, ack.track_id, ack.kind, &ack.by, ack.header.capture_ns, nonce)
}

/// Signs `ack` (robot from `ack.header.robot`, issue time `ack.header.capture_ns`) with a fresh
/// random nonce.
pub fn sign(key: &AckKey, ack: &mut AlertAck) {
    sign_with_nonce(key, ack, rand::random());
}

/// Signs with a given nonce (tests; a caller with its own randomness).
pub fn sign_with_nonce(key: &AckKey, ack: &mut AlertAck, nonce: [u8; NONCE_LEN]) {
    let mut mac = key.mac();
    mac.update(&canonical_of(ack, &nonce));
    ack.signature = Some(AckSignature { nonce: hex::encode(nonce), mac: hex::encode(mac.finalize().into_bytes()) });
}

/// Why an acknowledgement was refused; [`AckRefused::reason`] is its metric label.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum AckRefused {
    #[error("unsigned")]
    Unsigned,
    #[error("no acknowledgement key for robot `{0}`")]
    UnknownRobot(String),
    #[error("the key names robot `{key}`, the message robot `{header}`")]
    WrongRobot { key: String, header: String },
    #[error("the signature is not hex of the right length")]
    Malformed,
    #[error("the signature does not match the robot's key")]
    BadSignature,
    #[error("issued {age_ns} ns before the robot's clock (at most {max_ns} ns), or before a newer one already forgotten")]
    Stale { age_ns: i64, max_ns: i64 },
    #[error("issued {ahead_ns} ns after the robot's clock (at most {max_ns} ns)")]
    FromTheFuture { ahead_ns: i64, max_ns: i64 },
    #[error("already accepted once (replayed)")]
    Replayed,
}

impl AckRefused {
    /// A fixed label per kind of refusal, for counting.
    pub fn reason(&self) -> &'static str {
        match self {
            AckRefused::Unsigned => "unsigned",
            AckRefused::UnknownRobot(_) => "unknown_robot",
            AckRefused::WrongRobot { .. } => "wrong_robot",
            AckRefused::Malformed => "malformed",
            AckRefused::BadSignature => "bad_signature",
            AckRefused::Stale { .. } => "stale",
            AckRefused::FromTheFuture { .. } => "future",
            AckRefused::Replayed => "replayed",
        }
    }
}

/// How fresh an acknowledgement must be, and how many a robot remembers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AckBounds {
    /// Oldest issue time accepted, behind the robot's clock: covers the tether's latency and
    /// the topside's view lagging the robot; an ack older than this is refused, so nonces need
    /// be kept only this long.
    pub max_age_ns: i64,
    /// Newest issue time accepted, ahead of the robot's clock: the topside may have seen a
    /// frame newer than the newest prediction the monitor has (the pose and window delays).
    pub max_ahead_ns: i64,
    /// Acknowledgements remembered per robot. When full, the oldest is forgotten and nothing
    /// issued at or before it is accepted any more, so a full book refuses rather than
    /// forgets a replay. Only correctly signed acks enter it: at human pace, far below this.
    pub max_remembered: usize,
}

impl Default for AckBounds {
    fn default() -> Self {
        AckBounds { max_age_ns: 60_000_000_000, max_ahead_ns: 30_000_000_000, max_remembered: 1024 }
    }
}

/// The acknowledgements one robot accepted that are still fresh.
#[derive(Debug, Default)]
struct Remembered {
    /// (issue time, nonce) of each, oldest first.
    seen: BTreeSet<(i64, [u8; NONCE_LEN])>,
    /// Nothing issued at or before this is accepted: every accepted ack after it is in `seen`.
    floor: Option<i64>,
}

/// The monitor's check of acknowledgements: pure, fed the robot's clock by its caller.
#[derive(Debug)]
pub struct AckVerifier {
    keys: AckKeys,
    bounds: AckBounds,
    robots: BTreeMap<String, Remembered>,
}

impl AckVerifier {
    pub fn new(keys: AckKeys, bounds: AckBounds) -> AckVerifier {
        AckVerifier { keys, bounds, robots: BTreeMap::new() }
    }

    /// Accepts `ack`, received on robot `key_robot`'s ack key, when the robot's clock reads
    /// `now_ns`; or says why not. Only an accepted ack changes the verifier's state (its
    /// nonce is remembered): a forgery costs nothing but its check.
    pub fn verify(&mut self, key_robot: &str, ack: &AlertAck, now_ns: i64) -> Result<(), AckRefused> {
        let sig = ack.signature.as_ref().ok_or(AckRefused::Unsigned)?;
        if ack.header.robot != key_robot {
            return Err(AckRefused::WrongRobot { key: key_robot.to_string(), header: ack.header.robot.clone() });
        }
        let key = self.keys.get(key_robot).ok_or_else(|| AckRefused::UnknownRobot(key_robot.to_string()))?;
        let nonce: [u8; NONCE_LEN] = hex::decode(&sig.nonce).ok().and_then(|n| n.try_into().ok()).ok_or(AckRefused::Malformed)?;
        let tag = hex::decode(&sig.mac).ok().filter(|t| t.len() == 32).ok_or(AckRefused::Malformed)?;
        let mut mac = key.mac();
        mac.update(&canonical_of(ack, &nonce));
        // Constant-time comparison (hmac's verify).
        mac.verify_slice(&tag).map_err(|_| AckRefused::BadSignature)?;

        let b = self.bounds;
        let issued = ack.header.capture_ns;
        let ahead = issued.saturating_sub(now_ns);
        if ahead > b.max_ahead_ns {
            return Err(AckRefused::FromTheFuture { ahead_ns: ahead, max_ns: b.max_ahead_ns });
        }
        let age = now_ns.saturating_sub(issued);
        let book = self.robots.entry(key_robot.to_string()).or_default();
        // Forget what has gone stale anyway, and never accept it again whatever the clock does.
        let cutoff = now_ns.saturating_sub(b.max_age_ns).saturating_sub(1);
        if book.floor.is_none_or(|f| f < cutoff) {
            book.floor = Some(cutoff);
        }
        let floor = book.floor.unwrap_or(cutoff);
        book.seen.retain(|&(t, _)| t > floor);
        if age > b.max_age_ns || issued <= floor {
            return Err(AckRefused::Stale { age_ns: age, max_ns: b.max_age_ns });
        }
        if book.seen.contains(&(issued, nonce)) {
            return Err(AckRefused::Replayed);
        }
        while book.seen.len() >= b.max_remembered.max(1) {
            match book.seen.pop_first() {
                Some((t, _)) => book.floor = Some(book.floor.map_or(t, |f| f.max(t))),
                None => break,
            }
        }
        // The ack that made room may have raised the floor past this one.
        if book.floor.is_some_and(|f| issued <= f) {
            return Err(AckRefused::Stale { age_ns: age, max_ns: b.max_age_ns });
        }
        book.seen.insert((issued, nonce));
        Ok(())
    }

    /// Acknowledgements remembered for `robot` (bounded by [`AckBounds::max_remembered`]).
    pub fn remembered(&self, robot: &str) -> usize {
        self.robots.get(robot).map_or(0, |r| r.seen.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use diverwatch_proto::Header;

    const KEY: &str = "6b2f0c1d9e8a7b6c5d4e3f2a1b0c9d8e7f6a5b4c3d2e1f0a9b8c7d6e5f4a3b2c";
    const OTHER: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";
    const S: i64 = 1_000_000_000;

    fn keys() -> AckKeys {
        AckKeys::from_toml(&format!("[robots.auv1]\nkey = \"{KEY}\"\n[robots.auv2]\nkey = \"{OTHER}\"\n")).unwrap()
    }

    fn ack(robot: &str, issued_ns: i64) -> AlertAck {
        AlertAck {
            header: Header { robot: robot.into(), seq: 7, capture_ns: issued_ns },
            track_id: 3,
            kind: Some(AlertKind::Stopped),
            by: "alice".into(),
            signature: None,
        }
    }

    fn signed(robot: &str, issued_ns: i64, nonce: u8) -> AlertAck {
        let mut a = ack(robot, issued_ns);
        sign_with_nonce(keys().get(robot).unwrap(), &mut a, [nonce; NONCE_LEN]);
        a
    }

    fn verifier() -> AckVerifier {
        AckVerifier::new(keys(), AckBounds::default())
    }

    #[test]
    fn a_fresh_signed_ack_is_accepted_once() {
        let mut v = verifier();
        let a = signed("auv1", 100 * S, 1);
        assert_eq!(v.verify("auv1", &a, 101 * S), Ok(()));
        assert_eq!(v.verify("auv1", &a, 101 * S), Err(AckRefused::Replayed));
        assert_eq!(v.verify("auv1", &a, 130 * S), Err(AckRefused::Replayed), "replayed later, still fresh");
        // Another nonce at the same time is another acknowledgement.
        assert_eq!(v.verify("auv1", &signed("auv1", 100 * S, 2), 101 * S), Ok(()));
        // The random nonces of `sign` differ.
        let (mut x, mut y) = (ack("auv1", 100 * S), ack("auv1", 100 * S));
        sign(keys().get("auv1").unwrap(), &mut x);
        sign(keys().get("auv1").unwrap(), &mut y);
        assert_ne!(x.signature, y.signature);
        assert_eq!(v.verify("auv1", &x, 101 * S), Ok(()));
        assert_eq!(v.verify("auv1", &y, 101 * S), Ok(()));
    }

    #[test]
    fn unsigned_acks_are_refused() {
        let mut v = verifier();
        let e = v.verify("auv1", &ack("auv1", 100 * S), 100 * S).unwrap_err();
        assert_eq!((e.clone(), e.reason()), (AckRefused::Unsigned, "unsigned"));
    }

    #[test]
    fn wrongly_signed_acks_are_refused() {
        let mut v = verifier();
        // auv2's key on auv1's ack.
        let mut a = ack("auv1", 100 * S);
        sign_with_nonce(keys().get("auv2").unwrap(), &mut a, [1; NONCE_LEN]);
        assert_eq!(v.verify("auv1", &a, 100 * S), Err(AckRefused::BadSignature));
        // Every signed field, changed after signing.
        let good = signed("auv1", 100 * S, 1);
        let tampered: [fn(&mut AlertAck); 5] = [
            |a| a.track_id = 4,
            |a| a.kind = None,
            |a| a.by = "mallory".into(),
            |a| a.header.capture_ns += 1,
            |a| {
                if let Some(s) = &mut a.signature {
                    s.nonce = hex::encode([2u8; NONCE_LEN]);
                }
            },
        ];
        for (i, t) in tampered.iter().enumerate() {
            let mut a = good.clone();
            t(&mut a);
            assert_eq!(v.verify("auv1", &a, 100 * S), Err(AckRefused::BadSignature), "change {i}");
        }
        // A signature for auv1 sent on auv2's key: the robots disagree before any key is tried.
        assert!(matches!(v.verify("auv2", &good, 100 * S), Err(AckRefused::WrongRobot { .. })));
        let mut moved = good.clone();
        moved.header.robot = "auv2".into();
        assert_eq!(v.verify("auv2", &moved, 100 * S), Err(AckRefused::BadSignature));
        // A robot without a key, and signatures that are not hex of the right size.
        let mut a = good.clone();
        a.header.robot = "auv9".into();
        assert_eq!(v.verify("auv9", &a, 100 * S), Err(AckRefused::UnknownRobot("auv9".into())));
        for (nonce, mac) in [("zz", "00"), ("00", "00"), (&hex::encode([1u8; 16])[..], "abcd"), (&hex::encode([1u8; 17])[..], &"00".repeat(32)[..])] {
            let mut a = good.clone();
            a.signature = Some(AckSignature { nonce: nonce.into(), mac: mac.into() });
            assert_eq!(v.verify("auv1", &a, 100 * S), Err(AckRefused::Malformed), "{nonce} {mac}");
        }
        // The forgeries left nothing behind: the genuine ack is still accepted, once.
        assert_eq!(v.remembered("auv1"), 0);
        assert_eq!(v.verify("auv1", &good, 100 * S), Ok(()));
    }

    #[test]
    fn stale_and_future_acks_are_refused() {
        let mut v = verifier();
        assert_eq!(v.verify("auv1", &signed("auv1", 100 * S, 2), 160 * S), Ok(()), "exactly max_age old");
        let e = v.verify("auv1", &signed("auv1", 100 * S, 1), 161 * S).unwrap_err();
        assert_eq!(e.reason(), "stale");
        assert_eq!(v.verify("auv1", &signed("auv1", 131 * S, 3), 100 * S).unwrap_err().reason(), "future");
        assert_eq!(v.verify("auv1", &signed("auv1", 130 * S, 4), 100 * S), Ok(()));
        // Clocks at the ends of i64 saturate instead of overflowing.
        assert_eq!(v.verify("auv1", &signed("auv1", i64::MIN, 5), i64::MAX).unwrap_err().reason(), "stale");
        assert_eq!(v.verify("auv1", &signed("auv1", i64::MAX, 6), i64::MIN).unwrap_err().reason(), "future");
    }

    #[test]
    fn a_replay_after_the_clock_went_back_is_still_refused() {
        let mut v = verifier();
        let a = signed("auv1", 100 * S, 1);
        assert_eq!(v.verify("auv1", &a, 100 * S), Ok(()));
        // The clock runs on: the ack is forgotten, being stale ...
        assert_eq!(v.verify("auv1", &signed("auv1", 200 * S, 2), 200 * S), Ok(()));
        assert_eq!(v.remembered("auv1"), 1);
        // ... and stays refused if the clock is set back to when it was fresh.
        assert_eq!(v.verify("auv1", &a, 100 * S).unwrap_err().reason(), "stale");
    }

    #[test]
    fn memory_is_bounded_and_a_full_book_refuses_rather_than_forgets() {
        let bounds = AckBounds { max_remembered: 4, ..AckBounds::default() };
        let mut v = AckVerifier::new(keys(), bounds);
        let acks: Vec<AlertAck> = (0..10).map(|i| signed("auv1", 100 * S + i, i as u8)).collect();
        for a in &acks {
            assert_eq!(v.verify("auv1", a, 101 * S), Ok(()));
        }
        assert_eq!(v.remembered("auv1"), 4);
        // The forgotten ones are refused (stale), the remembered ones replayed: none accepted.
        for (i, a) in acks.iter().enumerate() {
            let want = if i < 6 { "stale" } else { "replayed" };
            assert_eq!(v.verify("auv1", a, 101 * S).unwrap_err().reason(), want, "ack {i}");
        }
        // A new ack, newer than the floor, is still accepted.
        assert_eq!(v.verify("auv1", &signed("auv1", 100 * S + 20, 99), 101 * S), Ok(()));
        // Robots are separate books.
        assert_eq!(v.verify("auv2", &signed("auv2", 100 * S, 1), 101 * S), Ok(()));
        assert_eq!(v.remembered("auv1"), 4);
    }

    #[test]
    fn the_canonical_encoding_separates_its_fields() {
        let n = [0u8; NONCE_LEN];
        // "ab" + "c" and "a" + "bc" must not collide.
        assert_ne!(canonical("ab", 1, None, "c", 0, &n), canonical("a", 1, None, "bc", 0, &n));
        assert_ne!(canonical("r", 1, None, "x", 0, &n), canonical("r", 1, Some(AlertKind::Stopped), "x", 0, &n));
        assert_ne!(canonical("r", 1, Some(AlertKind::Lost), "x", 0, &n), canonical("r", 1, Some(AlertKind::Stopped), "x", 0, &n));
        // The encoding is fixed: a change here breaks every deployed robot.
        let fixed = canonical("auv1", 3, Some(AlertKind::Stopped), "alice", 5, &[7; NONCE_LEN]);
        // Computed independently (Python's struct.pack) from the layout documented above.
        assert_eq!(
            hex::encode(&fixed),
            "0000001d646976657277617463682d61636b2d686d61632d7368613235362d76310000000461757631000000030100000007\
             73746f7070656400000005616c696365000000000000000507070707070707070707070707070707"
        );
    }

    #[test]
    fn key_files_are_checked() {
        assert_eq!(keys().len(), 2);
        assert_eq!(keys().robots().collect::<Vec<_>>(), ["auv1", "auv2"]);
        assert!(!format!("{:?}", keys()).contains(&KEY[..8]), "Debug must not show a key");
        let bad = [
            ("[robots.auv1]\nkey = \"abcd\"\n".to_string(), "bytes"),
            (format!("[robots.auv1]\nkey = \"{KEY} \"\n"), "hex digits only"),
            (format!("[robots.auv1]\nkey = \"{}\"\n", "00".repeat(32)), "repeated byte"),
            (format!("[robots.\"a/b\"]\nkey = \"{KEY}\"\n"), "robot name"),
            (format!("[robots.\"\"]\nkey = \"{KEY}\"\n"), "robot name"),
            (format!("[robots.auv1]\nkey = \"{KEY}\"\nkeyy = 1\n"), "unknown field"),
            ("[robots]\n".to_string(), "no robot"),
            ("robots = 3\n".to_string(), "invalid type"),
        ];
        for (text, want) in bad {
            let e = AckKeys::from_toml(&text).unwrap_err().to_string();
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn the_example_key_file_in_deploy_loads_and_loose_permissions_are_refused() {
        let example =
            Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("../../deploy/ack-keys.example.toml");
        let text = std::fs::read_to_string(&example).unwrap();
        let keys = AckKeys::from_toml(&text).unwrap();
        assert!(keys.get("auv1").is_some(), "{keys:?}");
        let dir = std::env::temp_dir().join(format!("diverwatch-ack-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ack-keys.toml");
        std::fs::write(&path, &text).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
            let e = AckKeys::load(&path).unwrap_err().to_string();
            assert!(e.contains("chmod 600"), "{e}");
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        assert_eq!(AckKeys::load(&path).unwrap(), keys);
        let e = AckKeys::load(&dir.join("missing.toml")).unwrap_err().to_string();
        assert!(e.contains("missing.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
