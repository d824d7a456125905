//! Who may do what: bearer tokens with a role, read from a TOML file, compared in constant
//! time. Pure: [`TokenBook::authenticate`] and [`authorize`] decide, the HTTP layer only maps
//! their errors to status codes.
//!
//! ```toml
//! # Anyone who can reach the server may watch without a token (default false).
//! allow_anonymous_view = false
//!
//! [[tokens]]
//! name = "alice"            # recorded with every acknowledgement she makes
//! role = "supervisor"       # or "viewer"
//! token = "a-long-random-secret"   # or sha256 = "<hex of the secret's SHA-256>"
//! ```

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;
use subtle::ConstantTimeEq;
use thiserror::Error;

/// Shortest secret accepted in a tokens file: a guessable token is no token.
pub const MIN_TOKEN_LEN: usize = 16;

/// What a token allows. Ordered: a supervisor may do everything a viewer may.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Watches live data and downloads recordings; cannot write.
    Viewer,
    /// Also acknowledges alerts and changes configuration.
    Supervisor,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Supervisor => "supervisor",
        }
    }
}

/// Someone the server has recognised.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Principal {
    pub name: String,
    pub role: Role,
}

/// One entry of the tokens file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenEntry {
    /// Person or system the token belongs to.
    name: String,
    role: Role,
    /// The secret itself.
    #[serde(default)]
    token: Option<String>,
    /// Or the hex SHA-256 of the secret, so the file need not hold the secret.
    #[serde(default)]
    sha256: Option<String>,
}

/// The tokens file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokensFile {
    /// Whether requests without a token may read live data (the dashboard's streams and
    /// snapshot). Writes and recording downloads always need a token.
    #[serde(default)]
    allow_anonymous_view: bool,
    #[serde(default)]
    tokens: Vec<TokenEntry>,
}

/// A configuration problem in the tokens file; each names the entry at fault.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum TokensError {
    #[error("cannot read the tokens file {path}: {what}")]
    Read { path: String, what: String },
    #[error("tokens file: {0}")]
    Parse(String),
    #[error("tokens file, entry {index} ({name}): {what}")]
    Entry { index: usize, name: String, what: String },
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum AuthError {
    /// No `Authorization: Bearer` header where one is needed (HTTP 401).
    #[error("this needs a token: send `Authorization: Bearer <token>`")]
    Missing,
    /// A header that is not `Bearer <token>` (HTTP 401).
    #[error("the Authorization header must be `Bearer <token>`")]
    Malformed,
    /// A token no entry of the tokens file holds (HTTP 401).
    #[error("unknown token")]
    Unknown,
    /// A known token whose role is too low (HTTP 403).
    #[error("this needs the {needed} role")]
    Forbidden { needed: &'static str },
}

impl AuthError {
    /// The HTTP status the refusal maps to.
    pub fn status(self) -> u16 {
        match self {
            AuthError::Forbidden { .. } => 403,
            _ => 401,
        }
    }
}

#[derive(Debug, Clone)]
struct Known {
    name: String,
    role: Role,
    digest: [u8; 32],
}

/// Every token the server knows, as SHA-256 digests (the secrets are not kept).
#[derive(Debug, Clone, Default)]
pub struct TokenBook {
    known: Vec<Known>,
    allow_anonymous_view: bool,
}

fn digest(secret: &[u8]) -> [u8; 32] {
    Sha256::digest(secret).into()
}

fn parse_hex32(s: &str) -> Option<[u8; 32]> {
    // Hex digits only: `from_str_radix` alone takes a sign, so `+f` would pass for `0f`.
    if s.len() != 64 || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

impl TokenBook {
    /// A book with no tokens: every write is refused, and viewing needs `allow_anonymous_view`.
    pub fn empty(allow_anonymous_view: bool) -> Self {
        TokenBook { known: Vec::new(), allow_anonymous_view }
    }

    /// Parses a tokens file's text.
    pub fn from_toml(text: &str) -> Result<Self, TokensError> {
        let file: TokensFile = toml::from_str(text).map_err(|e| TokensError::Parse(e.to_string()))?;
        let mut book = TokenBook::empty(file.allow_anonymous_view);
        for (index, e) in file.tokens.into_iter().enumerate() {
            let bad = |what: &str| TokensError::Entry { index, name: e.name.clone(), what: what.to_string() };
            if e.name.trim().is_empty() {
                return Err(bad("empty name"));
            }
            let d = match (&e.token, &e.sha256) {
                // The header's secret is trimmed before it is compared: such a token could
                // never be presented.
                (Some(t), None) if t.trim() != t => return Err(bad("token starts or ends with whitespace")),
                (Some(t), None) if t.len() >= MIN_TOKEN_LEN => digest(t.as_bytes()),
                (Some(_), None) => return Err(bad(&format!("token shorter than {MIN_TOKEN_LEN} characters"))),
                (None, Some(h)) => parse_hex32(h).ok_or_else(|| bad("sha256 must be 64 hex digits"))?,
                (Some(_), Some(_)) => return Err(bad("give `token` or `sha256`, not both")),
                (None, None) => return Err(bad("needs `token` or `sha256`")),
            };
            if book.known.iter().any(|k| k.digest == d) {
                return Err(bad("the same token as an earlier entry"));
            }
            book.known.push(Known { name: e.name, role: e.role, digest: d });
        }
        Ok(book)
    }

    /// Reads a tokens file.
    pub fn load(path: &Path) -> Result<Self, TokensError> {
        let text = std::fs::read_to_string(path).map_err(|e| TokensError::Read { path: path.display().to_string(), what: e.to_string() })?;
        Self::from_toml(&text)
    }

    /// Adds a token (the demo's generated ones).
    pub fn insert(&mut self, name: &str, role: Role, secret: &str) {
        self.known.push(Known { name: name.to_string(), role, digest: digest(secret.as_bytes()) });
    }

    /// Opens (or closes) live viewing to requests without a token.
    pub fn set_allow_anonymous_view(&mut self, on: bool) {
        self.allow_anonymous_view = on;
    }

    pub fn allow_anonymous_view(&self) -> bool {
        self.allow_anonymous_view
    }

    pub fn len(&self) -> usize {
        self.known.len()
    }

    pub fn is_empty(&self) -> bool {
        self.known.is_empty()
    }

    /// Who an `Authorization` header value belongs to. Every known digest is compared, in
    /// constant time, whatever matches first, so the time taken says nothing about which
    /// tokens exist.
    pub fn authenticate(&self, authorization: Option<&str>) -> Result<Principal, AuthError> {
        let header = authorization.ok_or(AuthError::Missing)?;
        let (scheme, secret) = header.trim().split_once(' ').ok_or(AuthError::Malformed)?;
        let secret = secret.trim();
        if !scheme.eq_ignore_ascii_case("bearer") || secret.is_empty() {
            return Err(AuthError::Malformed);
        }
        let d = digest(secret.as_bytes());
        let mut found: Option<&Known> = None;
        for k in &self.known {
            if bool::from(k.digest.ct_eq(&d)) {
                found = Some(k);
            }
        }
        found.map(|k| Principal { name: k.name.clone(), role: k.role }).ok_or(AuthError::Unknown)
    }

    /// May this request read live data? `Ok(None)` for an anonymous viewer where allowed.
    pub fn may_view(&self, authorization: Option<&str>) -> Result<Option<Principal>, AuthError> {
        match (authorization, self.allow_anonymous_view) {
            (None, true) => Ok(None),
            (a, _) => self.authenticate(a).map(Some),
        }
    }
}

/// Whether `who` has at least role `needed`.
pub fn authorize(who: &Principal, needed: Role) -> Result<(), AuthError> {
    if who.role >= needed { Ok(()) } else { Err(AuthError::Forbidden { needed: needed.name() }) }
}

/// The one place a query string is checked: tokens never travel in URLs (they end up in logs
/// and browser histories), so a URL that tries is refused rather than ignored.
/// The name is compared as a server would decode it (`%74oken` is `token`, issue 14).
pub fn token_in_query(query: Option<&str>) -> bool {
    query.is_some_and(|q| {
        q.split(['&', ';']).any(|kv| {
            let k = percent_decoded(kv.split('=').next().unwrap_or("")).trim().to_ascii_lowercase();
            matches!(k.as_str(), "token" | "access_token" | "auth" | "authorization" | "bearer")
        })
    })
}

/// `s` with `%XX` escapes and `+` decoded (application/x-www-form-urlencoded); an escape that
/// is not two hex digits is kept as it is.
fn percent_decoded(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| char::from(c).to_digit(16);
        match (b[i], b.get(i + 1).copied().and_then(hex), b.get(i + 2).copied().and_then(hex)) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (b'+', _, _) => {
                out.push(b' ');
                i += 1;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
        [[tokens]]
        name = "alice"
        role = "supervisor"
        token = "alice-secret-0123456789"

        [[tokens]]
        name = "bob"
        role = "viewer"
        sha256 = "5a2c1b0e0f0f76c5e0b6b9c3a5d1c7e1a3f9e4c7b2d8a6f0e1c3b5d7f9a2c4e6"
    "#;

    fn book() -> TokenBook {
        TokenBook::from_toml(FILE).unwrap()
    }

    #[test]
    fn a_supervisor_token_authenticates_with_its_name_and_role() {
        let p = book().authenticate(Some("Bearer alice-secret-0123456789")).unwrap();
        assert_eq!(p, Principal { name: "alice".into(), role: Role::Supervisor });
        assert!(authorize(&p, Role::Supervisor).is_ok());
        assert!(authorize(&p, Role::Viewer).is_ok());
    }

    #[test]
    fn a_token_given_as_its_digest_authenticates() {
        let secret = "bob-secret-abcdefghijkl";
        let hex: String = digest(secret.as_bytes()).iter().map(|b| format!("{b:02x}")).collect();
        let text = FILE.replace("5a2c1b0e0f0f76c5e0b6b9c3a5d1c7e1a3f9e4c7b2d8a6f0e1c3b5d7f9a2c4e6", &hex);
        let b = TokenBook::from_toml(&text).unwrap();
        let p = b.authenticate(Some(&format!("bearer {secret}"))).unwrap();
        assert_eq!(p.role, Role::Viewer);
        assert_eq!(authorize(&p, Role::Supervisor), Err(AuthError::Forbidden { needed: "supervisor" }));
        assert_eq!(AuthError::Forbidden { needed: "supervisor" }.status(), 403);
    }

    #[test]
    fn missing_malformed_and_forged_tokens_are_refused_with_401() {
        let b = book();
        assert_eq!(b.authenticate(None), Err(AuthError::Missing));
        for bad in ["alice-secret-0123456789", "Basic alice-secret-0123456789", "Bearer ", "Bearer"] {
            assert_eq!(b.authenticate(Some(bad)), Err(AuthError::Malformed), "{bad}");
        }
        // One character off, a prefix, and a longer string: all unknown.
        for forged in ["alice-secret-0123456788", "alice-secret-012345678", "alice-secret-0123456789x"] {
            assert_eq!(b.authenticate(Some(&format!("Bearer {forged}"))), Err(AuthError::Unknown), "{forged}");
        }
        for e in [AuthError::Missing, AuthError::Malformed, AuthError::Unknown] {
            assert_eq!(e.status(), 401);
        }
    }

    #[test]
    fn anonymous_viewing_only_where_the_file_allows_it() {
        let b = book();
        assert_eq!(b.may_view(None), Err(AuthError::Missing));
        let open = TokenBook::from_toml(&format!("allow_anonymous_view = true\n{FILE}")).unwrap();
        assert_eq!(open.may_view(None), Ok(None));
        // A token that is sent must still be a real one.
        assert_eq!(open.may_view(Some("Bearer nope-nope-nope-nope")), Err(AuthError::Unknown));
    }

    #[test]
    fn bad_files_are_clear_errors_naming_the_entry() {
        let short = "[[tokens]]\nname = \"x\"\nrole = \"viewer\"\ntoken = \"short\"\n";
        let e = TokenBook::from_toml(short).unwrap_err();
        assert!(e.to_string().contains("entry 0 (x)") && e.to_string().contains("shorter"), "{e}");
        let role = "[[tokens]]\nname = \"x\"\nrole = \"admin\"\ntoken = \"0123456789abcdef\"\n";
        assert!(matches!(TokenBook::from_toml(role), Err(TokensError::Parse(_))));
        let dup = "[[tokens]]\nname = \"a\"\nrole = \"viewer\"\ntoken = \"0123456789abcdef\"\n[[tokens]]\nname = \"b\"\nrole = \"supervisor\"\ntoken = \"0123456789abcdef\"\n";
        assert!(TokenBook::from_toml(dup).unwrap_err().to_string().contains("entry 1 (b)"));
        let both = "[[tokens]]\nname = \"a\"\nrole = \"viewer\"\ntoken = \"0123456789abcdef\"\nsha256 = \"00\"\n";
        assert!(TokenBook::from_toml(both).unwrap_err().to_string().contains("not both"));
        let hex = "[[tokens]]\nname = \"a\"\nrole = \"viewer\"\nsha256 = \"zz\"\n";
        assert!(TokenBook::from_toml(hex).unwrap_err().to_string().contains("64 hex"));
        // Issue 14: 64 characters that `from_str_radix` took for hex (it accepts a sign), and
        // a token that could never be presented (the header is trimmed).
        let signed = format!("[[tokens]]\nname = \"a\"\nrole = \"viewer\"\nsha256 = \"{}\"\n", "+f".repeat(32));
        let e = TokenBook::from_toml(&signed).unwrap_err().to_string();
        assert!(e.contains("entry 0 (a)") && e.contains("64 hex"), "{e}");
        for t in ["0123456789abcdef  ", " 0123456789abcdef", "0123456789abcdef\t"] {
            let spaced = format!("[[tokens]]\nname = \"a\"\nrole = \"viewer\"\ntoken = {t:?}\n");
            let e = TokenBook::from_toml(&spaced).unwrap_err().to_string();
            assert!(e.contains("entry 0 (a)") && e.contains("whitespace"), "{e}");
        }
        let unknown = "[[tokens]]\nname = \"a\"\nrole = \"viewer\"\ntoken = \"0123456789abcdef\"\npassword = \"x\"\n";
        assert!(matches!(TokenBook::from_toml(unknown), Err(TokensError::Parse(_))));
    }

    #[test]
    fn tokens_in_query_strings_are_spotted() {
        assert!(token_in_query(Some("token=abc")));
        assert!(token_in_query(Some("a=1&Access_Token=abc")));
        assert!(!token_in_query(Some("since=5&tokenize=1")));
        assert!(!token_in_query(None));
        // Escaped names are what a server decodes them to (issue 14: `?%74oken=` passed).
        for q in ["%74oken=abc", "%54OKEN=abc", "a=1&access%5Ftoken=x", "%61uth=x", "to%6Ben", "token%20=x", "token+=x"] {
            assert!(token_in_query(Some(q)), "{q}");
        }
        assert!(!token_in_query(Some("%74okenize=1&x=%74oken")));
        assert!(!token_in_query(Some("%zz=1&%")));
    }
}
