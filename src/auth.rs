//! API keys and roles (qdrant's API keys, Triton's model-control split), free of any transport.
//!
//! A key file holds one key a line as `sha256:<64 hex digits> <role> <name>`: the SHA-256 of
//! the key, never the key; `#` starts a comment. Roles:
//! - `predict`: predictions (CovarianceService, FilterService) and reading models;
//! - `jobs`: submitting, reading and cancelling labelling and evaluation jobs, reading labels;
//! - `admin`: everything, model reload and job delete included.
//!
//! [`KeySet::authenticate`] hashes the presented key and compares it with every entry in
//! constant time; [`new_key`] makes a key and the line that admits it (`scancov keys add`).

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use sha2::{Digest, Sha256};

/// What a key may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Predict,
    Jobs,
    Admin,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Predict, Role::Jobs, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Predict => "predict",
            Role::Jobs => "jobs",
            Role::Admin => "admin",
        }
    }

    /// Whether a key of this role may do what needs `required`: admin may do everything, the
    /// other roles only their own.
    pub fn grants(self, required: Role) -> bool {
        self == Role::Admin || self == required
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| format!("unknown role `{s}` (expected predict, jobs or admin)"))
    }
}

/// Who made a call: the name of its key (absent on an open server). The auth layer puts it in
/// the request's extensions; submissions record it and count it against `max_jobs_per_key`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller(pub String);

/// One admitted key: the hash of the key, its role and a name for logs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyEntry {
    pub sha256: [u8; 32],
    pub role: Role,
    pub name: String,
}

/// Why a key file cannot be used; the line number is 1-based.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error("api key file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("api key file {path} line {line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
}

/// The keys of one key file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeySet {
    entries: Vec<KeyEntry>,
}

/// What [`KeySet::authenticate`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeyCheck<'a> {
    Known(&'a KeyEntry),
    Unknown,
}

impl KeySet {
    /// Reads and checks `path`: every line well-formed, no hash or name twice.
    pub fn load(path: &Path) -> Result<KeySet, KeyFileError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| KeyFileError::Read {
            path: shown.clone(),
            source,
        })?;
        KeySet::parse(&text).map_err(|(line, message)| KeyFileError::Line {
            path: shown,
            line,
            message,
        })
    }

    /// Parses a key file's text; an error is (line, message).
    pub fn parse(text: &str) -> Result<KeySet, (usize, String)> {
        let mut entries: Vec<KeyEntry> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let entry = parse_line(line).map_err(|m| (i + 1, m))?;
            if entries.iter().any(|e| e.name == entry.name) {
                return Err((i + 1, format!("the name `{}` is used twice", entry.name)));
            }
            if entries.iter().any(|e| e.sha256 == entry.sha256) {
                return Err((i + 1, "this key hash is listed twice".into()));
            }
            entries.push(entry);
        }
        Ok(KeySet { entries })
    }

    pub fn entries(&self) -> &[KeyEntry] {
        &self.entries
    }

    /// The entry whose hash is SHA-256(`key`). Every entry is compared, each in constant
    /// time, so the time taken does not tell how much of a hash matched.
    pub fn authenticate(&self, key: &str) -> KeyCheck<'_> {
        let digest: [u8; 32] = Sha256::digest(key.as_bytes()).into();
        let mut found = None;
        for entry in &self.entries {
            if constant_time_eq(&entry.sha256, &digest) {
                found = Some(entry);
            }
        }
        found.map_or(KeyCheck::Unknown, KeyCheck::Known)
    }
}

fn parse_line(line: &str) -> Result<KeyEntry, String> {
    const FORM: &str = "expected `sha256:<64 hex digits> <role> <name>`";
    let fields: Vec<&str> = line.split_whitespace().collect();
    let [hash, role, name] = fields[..] else {
        return Err(format!("{FORM}, got {} fields", fields.len()));
    };
    let hex = hash
        .strip_prefix("sha256:")
        .ok_or_else(|| format!("{FORM}: the hash must start with `sha256:`"))?;
    // The value is not echoed: a key pasted by mistake must not reach the log.
    let sha256 = decode_hex(hex).ok_or_else(|| {
        format!("{FORM}: what follows `sha256:` is not 64 hex digits (the file holds hashes, never keys)")
    })?;
    Ok(KeyEntry {
        sha256,
        role: role.parse()?,
        name: name.to_string(),
    })
}

fn decode_hex(hex: &str) -> Option<[u8; 32]> {
    if hex.len() != 64 || !hex.is_ascii() {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

fn encode_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `a == b` for equal-length slices, in time independent of where they differ.
fn constant_time_eq(a: &[u8; 32], b: &[u8; 32]) -> bool {
    let diff = a
        .iter()
        .zip(b)
        .fold(0u8, |acc, (x, y)| acc | std::hint::black_box(x ^ y));
    std::hint::black_box(diff) == 0
}

/// The key-file line admitting `key` with `role` under `name`.
pub fn key_line(key: &str, role: Role, name: &str) -> String {
    let digest = Sha256::digest(key.as_bytes());
    format!("sha256:{} {role} {name}", encode_hex(&digest))
}

/// A fresh key: `scancov_` and 32 bytes from the operating system's random source, as hex.
pub fn new_key() -> String {
    let mut bytes = [0u8; 32];
    rand::fill(&mut bytes);
    format!("scancov_{}", encode_hex(&bytes))
}

/// Checks that `name` can stand in a key file (one word, printable) and is not taken in `keys`.
pub fn check_new_name(keys: &KeySet, name: &str) -> Result<(), String> {
    if name.is_empty()
        || name
            .chars()
            .any(|c| c.is_whitespace() || c.is_control() || c == '#')
    {
        return Err(format!(
            "key name `{name}` must be one word without `#` (it is logged on every refusal)"
        ));
    }
    if keys.entries.iter().any(|e| e.name == name) {
        return Err(format!("a key named `{name}` is already in the file"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_admits_exactly_its_key_with_its_role() {
        let line = key_line("secret-1", Role::Jobs, "labeller");
        // SHA-256("abc") is the FIPS 180-2 test vector: the hash is the standard one.
        assert!(key_line("abc", Role::Admin, "x").starts_with(
            "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad admin"
        ));
        let keys = KeySet::parse(&format!("# fleet keys\n\n{line}  # the labeller\n")).unwrap();
        match keys.authenticate("secret-1") {
            KeyCheck::Known(e) => {
                assert_eq!((e.role, e.name.as_str()), (Role::Jobs, "labeller"))
            }
            KeyCheck::Unknown => panic!("its own key is unknown"),
        }
        assert_eq!(keys.authenticate("secret-2"), KeyCheck::Unknown);
        assert_eq!(keys.authenticate(""), KeyCheck::Unknown);
        // The hash itself is not a key.
        let hex = line.split_whitespace().next().unwrap();
        assert_eq!(keys.authenticate(hex), KeyCheck::Unknown);
    }

    #[test]
    fn bad_lines_are_refused_with_their_number() {
        let good = key_line("k1", Role::Predict, "a");
        let cases = [
            (format!("{good}\nsha256:abc predict b"), 2, "64 hex digits"),
            (format!("{good}\nk2 predict b"), 2, "sha256:"),
            (
                format!(
                    "{good}\n{}",
                    key_line("k2", Role::Predict, "b").replace("predict", "root")
                ),
                2,
                "unknown role `root`",
            ),
            (
                format!("{good}\n{}", key_line("k2", Role::Jobs, "a")),
                2,
                "`a` is used twice",
            ),
            (
                format!("{good}\n{}", key_line("k1", Role::Jobs, "b")),
                2,
                "listed twice",
            ),
            (
                format!("\n\n{} extra", key_line("k3", Role::Jobs, "c")),
                3,
                "4 fields",
            ),
        ];
        for (text, line, needle) in cases {
            let (at, message) = KeySet::parse(&text).unwrap_err();
            assert_eq!(at, line, "{message}");
            assert!(message.contains(needle), "{message} lacks {needle}");
        }
        let e = KeySet::load(Path::new("/nonexistent/keys")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/keys"), "{e}");
    }

    #[test]
    fn admin_grants_everything_and_the_others_only_themselves() {
        for required in Role::ALL {
            assert!(Role::Admin.grants(required));
        }
        assert!(Role::Predict.grants(Role::Predict));
        assert!(!Role::Predict.grants(Role::Jobs));
        assert!(!Role::Predict.grants(Role::Admin));
        assert!(!Role::Jobs.grants(Role::Predict));
        assert!(!Role::Jobs.grants(Role::Admin));
        for r in Role::ALL {
            assert_eq!(r.as_str().parse::<Role>(), Ok(r));
        }
    }

    #[test]
    fn new_keys_differ_and_names_are_checked() {
        let (a, b) = (new_key(), new_key());
        assert_ne!(a, b);
        assert_eq!(a.len(), "scancov_".len() + 64);
        let keys = KeySet::parse(&key_line(&a, Role::Admin, "ops")).unwrap();
        assert!(check_new_name(&keys, "ci-runner").is_ok());
        assert!(
            check_new_name(&keys, "ops")
                .unwrap_err()
                .contains("already")
        );
        for bad in ["", "two words", "a#b", "tab\there"] {
            assert!(check_new_name(&keys, bad).is_err(), "{bad:?}");
        }
    }
}
