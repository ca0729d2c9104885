//! API keys: who is calling, and which resources are theirs.
//!
//! Keys are configured at start (`--api-keys-file`, `RIGIDITY_API_KEYS`), one `name:secret`
//! per entry. When any key is configured, every `/v1` request needs `Authorization: Bearer
//! <secret>`; `/metrics` and `/openapi.json` too when protected; `/healthz` and `/readyz`
//! never. The caller's key *name* becomes the [`Owner`] of what it creates, and is what the
//! logs show; a secret is never logged, printed by `Debug`, or kept in memory as text: only
//! its SHA-256 digest is kept, and a presented secret's digest is compared with every
//! configured digest in constant time.
//!
//! Without keys the service is open and every resource belongs to the empty owner `""`.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use anyhow::{Context, bail};
use axum::extract::{FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::{ConditionallySelectable, ConstantTimeEq};

use super::AppState;
use super::problem::ApiError;

/// The owner of every resource while the service runs without API keys.
pub const OPEN_OWNER: &str = "";

/// The `WWW-Authenticate` challenge of a request without credentials.
pub const CHALLENGE: &str = "Bearer realm=\"rigidity\"";

/// Secret text from a flag or an environment variable; `Debug` never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretText(pub String);

impl fmt::Debug for SecretText {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SecretText(<redacted>)")
    }
}

impl FromStr for SecretText {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self(s.to_string()))
    }
}

/// One configured key: its name and the SHA-256 digest of its secret.
#[derive(Clone)]
struct ApiKey {
    name: String,
    digest: [u8; 32],
}

/// The configured API keys (possibly none: an open service).
#[derive(Clone, Default)]
pub struct ApiKeys {
    keys: Vec<ApiKey>,
}

impl fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ApiKeys")
            .field("names", &self.names().collect::<Vec<_>>())
            .finish()
    }
}

/// Secrets shorter than this are accepted with a warning at start.
pub const SHORT_SECRET: usize = 16;

fn digest(secret: &[u8]) -> [u8; 32] {
    Sha256::digest(secret).into()
}

impl ApiKeys {
    /// No keys: the service is open.
    pub fn none() -> Self {
        Self::default()
    }

    /// Whether any key is configured.
    pub fn is_enabled(&self) -> bool {
        !self.keys.is_empty()
    }

    /// The key names, in configuration order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.keys.iter().map(|k| k.name.as_str())
    }

    /// Adds a key.
    ///
    /// # Errors
    /// An empty or malformed name, an empty secret or one with white space, or a name or
    /// secret already configured.
    pub fn add(&mut self, name: &str, secret: &str) -> anyhow::Result<()> {
        if name.is_empty() {
            bail!("the key name is empty");
        }
        if let Some(c) = name
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '@')))
        {
            bail!("the key name `{name}` contains `{c}`; use letters, digits, `-`, `_`, `.`, `@`");
        }
        if name.len() > 64 {
            bail!("the key name `{name}` is longer than 64 characters");
        }
        if secret.is_empty() {
            bail!("the secret of key `{name}` is empty");
        }
        if secret.chars().any(|c| c.is_whitespace() || c.is_control()) {
            bail!("the secret of key `{name}` contains white space or a control character");
        }
        if self.keys.iter().any(|k| k.name == name) {
            bail!("the key name `{name}` is configured twice");
        }
        let d = digest(secret.as_bytes());
        if self.keys.iter().any(|k| k.digest == d) {
            bail!("the secret of key `{name}` is also another key's secret");
        }
        self.keys.push(ApiKey {
            name: name.to_string(),
            digest: d,
        });
        Ok(())
    }

    /// Adds the keys of `text`: entries `name:secret` separated by newlines (and, when
    /// `commas`, also by commas). Blank entries and entries starting with `#` are skipped.
    /// Errors name `source` and the line (1-based).
    ///
    /// # Errors
    /// A malformed entry (see [`ApiKeys::add`]), or one without `:`.
    pub fn add_text(&mut self, text: &str, source: &str, commas: bool) -> anyhow::Result<()> {
        for (n, line) in text.lines().enumerate() {
            let entries: Vec<&str> = if commas {
                line.split(',').collect()
            } else {
                vec![line]
            };
            for entry in entries {
                let entry = entry.trim();
                if entry.is_empty() || entry.starts_with('#') {
                    continue;
                }
                let Some((name, secret)) = entry.split_once(':') else {
                    bail!(
                        "{source}, line {}: expected `name:secret`, found an entry without `:`",
                        n + 1
                    );
                };
                self.add(name.trim(), secret.trim())
                    .with_context(|| format!("{source}, line {}", n + 1))?;
                if secret.trim().len() < SHORT_SECRET {
                    tracing::warn!(
                        key = name.trim(),
                        "the secret of this API key is shorter than {SHORT_SECRET} characters"
                    );
                }
            }
        }
        Ok(())
    }

    /// Reads a keys file (one `name:secret` per line).
    ///
    /// # Errors
    /// When the file cannot be read or a line is malformed.
    pub fn add_file(&mut self, path: &Path) -> anyhow::Result<()> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the API keys file {}", path.display()))?;
        self.add_text(&text, &format!("API keys file {}", path.display()), false)
    }

    /// The name of the key whose secret is `secret`, if any. Compares the digest with
    /// every configured digest in constant time, whichever matches.
    pub fn identify(&self, secret: &[u8]) -> Option<&str> {
        let presented = digest(secret);
        let mut found = subtle::Choice::from(0);
        let mut index = 0u32;
        for (i, k) in self.keys.iter().enumerate() {
            let equal = k.digest.ct_eq(&presented);
            index = u32::conditional_select(&index, &(i as u32), equal);
            found |= equal;
        }
        if bool::from(found) {
            self.keys.get(index as usize).map(|k| k.name.as_str())
        } else {
            None
        }
    }
}

/// The key name that owns what a request creates and may read ([`OPEN_OWNER`] without
/// keys). Set by [`authenticate`]; extract it in a handler.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Owner(pub String);

impl Owner {
    /// Its name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Owner {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        parts
            .extensions
            .get::<Owner>()
            .cloned()
            .ok_or_else(|| ApiError::internal(&"a route ran without the authentication layer"))
    }
}

/// Whether `path` needs a key when keys are configured.
fn protected(state: &AppState, path: &str) -> bool {
    match path {
        "/healthz" | "/readyz" => false,
        "/metrics" => state.config.protect_metrics,
        "/openapi.json" => state.config.protect_openapi,
        p => p == "/v1" || p.starts_with("/v1/"),
    }
}

/// A 401 problem with the Bearer challenge.
fn unauthorized(detail: &str, invalid: bool) -> Response {
    let mut r = ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", detail).into_response();
    let challenge = if invalid {
        format!("{CHALLENGE}, error=\"invalid_token\"")
    } else {
        CHALLENGE.to_string()
    };
    if let Ok(v) = HeaderValue::from_str(&challenge) {
        r.headers_mut().insert(header::WWW_AUTHENTICATE, v);
    }
    r
}

/// The middleware: identifies the caller, refuses a protected request without a valid key
/// (401), and records the key name (never the secret) in the request's log span.
pub async fn authenticate(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let keys = &state.config.api_keys;
    let owner = if !keys.is_enabled() {
        Some(OPEN_OWNER.to_string())
    } else {
        let token = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| {
                let (scheme, rest) = v.trim().split_once(' ')?;
                scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
            });
        let needed = protected(&state, req.uri().path());
        match token {
            Some(t) => match keys.identify(t.as_bytes()) {
                Some(name) => Some(name.to_string()),
                None if needed => {
                    tracing::warn!("refused a request with an unknown API key");
                    return unauthorized("the API key is not valid", true);
                }
                None => None,
            },
            None if needed => {
                let detail = if req.headers().contains_key(header::AUTHORIZATION) {
                    "the Authorization header is not `Bearer <API key>`"
                } else {
                    "this request needs `Authorization: Bearer <API key>`"
                };
                return unauthorized(detail, false);
            }
            None => None,
        }
    };
    if let Some(owner) = owner {
        tracing::Span::current().record("owner", owner.as_str());
        req.extensions_mut().insert(Owner(owner));
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_entries_and_identifies_secrets() {
        let mut k = ApiKeys::none();
        k.add_text(
            "# studio keys\n\nalice:secret-of-alice-0001\n bob : secret-of-bob-00002 \n",
            "file",
            false,
        )
        .unwrap();
        assert!(k.is_enabled());
        assert_eq!(k.names().collect::<Vec<_>>(), ["alice", "bob"]);
        assert_eq!(k.identify(b"secret-of-bob-00002"), Some("bob"));
        assert_eq!(k.identify(b"secret-of-alice-0001"), Some("alice"));
        assert_eq!(k.identify(b"secret-of-alice-000"), None);
        assert_eq!(k.identify(b""), None);
        assert!(!format!("{k:?}").contains("secret-of"));
    }

    #[test]
    fn env_form_takes_commas() {
        let mut k = ApiKeys::none();
        k.add_text("a:one-secret-value,b:two-secret-value", "env", true)
            .unwrap();
        assert_eq!(k.identify(b"two-secret-value"), Some("b"));
    }

    #[test]
    fn malformed_entries_name_their_line() {
        let cases = [
            ("ok:aaaaaaaaaaaaaaaaaa\nnocolon\n", "line 2"),
            ("\n\n:secret-without-name", "line 3"),
            ("name:", "line 1"),
            ("a:x1\na:x2", "twice"),
            ("a:same\nb:same", "another key"),
            ("bad name:xxxx", "contains"),
            ("a:two words", "white space"),
        ];
        for (text, want) in cases {
            let e = ApiKeys::none()
                .add_text(text, "keys", false)
                .map(|_| ())
                .expect_err(text);
            let e = format!("{e:#}");
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
