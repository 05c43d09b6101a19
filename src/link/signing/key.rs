//! The signing key file: loading (raw or hex), the permission check, and a key type that is
//! never printed.
//!
//! [`SigningKey::from_file`] reads either exactly 32 raw bytes, or 64 hexadecimal digits
//! (either case) optionally followed by one `\n` or `\r\n`. Anything else is refused, and so is
//! a file that group or others may read or write (unix mode `& 0o077 != 0`): run
//! `chmod 600 <key>`. The key never appears in `Debug` output, error messages or logs.

use std::fmt;
use std::fs::{self, File};
use std::io::Read;
use std::path::Path;

use crate::link::signing::SigningError;

/// A 32-byte MAVLink 2 signing key. Never printed: `Debug` shows `SigningKey(<redacted>)`.
pub struct SigningKey([u8; 32]);

impl SigningKey {
    /// Wraps raw key bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// Reads a key file (32 raw bytes or 64 hex digits, see the module doc), refusing files
    /// that group or others can access.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, SigningError> {
        let path = path.as_ref();
        let read_err = |source| SigningError::ReadKey {
            path: path.to_owned(),
            source,
        };
        let file = File::open(path).map_err(read_err)?;
        let meta = file.metadata().map_err(read_err)?;
        if !meta.is_file() {
            return Err(SigningError::NotAFile {
                path: path.to_owned(),
            });
        }
        check_private(path, &meta)?;
        let mut content = Vec::with_capacity(128);
        file.take(128).read_to_end(&mut content).map_err(read_err)?;
        let key = parse_key(&content);
        // Do not leave key material behind in the heap.
        content.fill(0);
        key.ok_or_else(|| SigningError::Format {
            path: path.to_owned(),
            len: content.len(),
            not_hex: (64..=66).contains(&content.len()),
        })
        .map(Self)
    }

    pub(crate) fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }
}

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

impl Drop for SigningKey {
    fn drop(&mut self) {
        // Best effort without unsafe: black_box keeps the store from being optimised away.
        self.0 = [0; 32];
        std::hint::black_box(&self.0);
    }
}

#[cfg(unix)]
fn check_private(path: &Path, meta: &fs::Metadata) -> Result<(), SigningError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(SigningError::Permissions {
            path: path.to_owned(),
            mode,
        });
    }
    Ok(())
}

#[cfg(not(unix))]
fn check_private(_path: &Path, _meta: &fs::Metadata) -> Result<(), SigningError> {
    Ok(())
}

fn parse_key(content: &[u8]) -> Option<[u8; 32]> {
    if let Ok(raw) = <[u8; 32]>::try_from(content) {
        return Some(raw);
    }
    let hex = content
        .strip_suffix(b"\r\n")
        .or_else(|| content.strip_suffix(b"\n"))
        .unwrap_or(content);
    if hex.len() != 64 {
        return None;
    }
    let mut key = [0u8; 32];
    for (byte, pair) in key.iter_mut().zip(hex.chunks_exact(2)) {
        *byte = (hex_digit(pair[0])? << 4) | hex_digit(pair[1])?;
    }
    Some(key)
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;
    use std::sync::Arc;

    use super::*;
    use crate::link::signing::{SigningConfig, TimestampStore};

    fn temp_dir(name: &str) -> PathBuf {
        crate::link::fixtures::temp_dir(&format!("signing-{name}"))
    }

    #[cfg(unix)]
    fn write_key(path: &Path, content: &[u8], mode: u32) {
        use std::os::unix::fs::PermissionsExt;
        fs::write(path, content).expect("write key");
        fs::set_permissions(path, fs::Permissions::from_mode(mode)).expect("chmod");
    }

    const KEY: [u8; 32] = [
        0xa1, 0xb2, 0xc3, 0xd4, 0xe5, 0xf6, 0x07, 0x18, 0x29, 0x3a, 0x4b, 0x5c, 0x6d, 0x7e, 0x8f,
        0x90, 0x01, 0x12, 0x23, 0x34, 0x45, 0x56, 0x67, 0x78, 0x89, 0x9a, 0xab, 0xbc, 0xcd, 0xde,
        0xef, 0xf0,
    ];

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[cfg(unix)]
    #[test]
    fn key_file_raw_and_hex() {
        let dir = temp_dir("keys");
        let raw = dir.join("raw.key");
        write_key(&raw, &KEY, 0o600);
        assert_eq!(SigningKey::from_file(&raw).expect("raw").as_bytes(), &KEY);

        for (name, text) in [
            ("hex.key", hex(&KEY)),
            ("hexnl.key", format!("{}\n", hex(&KEY))),
            ("hexcrlf.key", format!("{}\r\n", hex(&KEY).to_uppercase())),
        ] {
            let p = dir.join(name);
            write_key(&p, text.as_bytes(), 0o400);
            assert_eq!(
                SigningKey::from_file(&p).expect(name).as_bytes(),
                &KEY,
                "{name}"
            );
        }

        let short = dir.join("short.key");
        write_key(&short, &KEY[..31], 0o600);
        assert!(matches!(
            SigningKey::from_file(&short),
            Err(SigningError::Format {
                len: 31,
                not_hex: false,
                ..
            })
        ));
        let bad_hex = dir.join("badhex.key");
        write_key(&bad_hex, "zz".repeat(32).as_bytes(), 0o600);
        assert!(matches!(
            SigningKey::from_file(&bad_hex),
            Err(SigningError::Format {
                len: 64,
                not_hex: true,
                ..
            })
        ));
        assert!(matches!(
            SigningKey::from_file(dir.join("missing.key")),
            Err(SigningError::ReadKey { .. })
        ));
        assert!(matches!(
            SigningKey::from_file(&dir),
            Err(SigningError::NotAFile { .. })
        ));
        let _ = fs::remove_dir_all(dir);
    }

    #[cfg(unix)]
    #[test]
    fn key_file_readable_by_others_is_refused_with_chmod_hint() {
        let dir = temp_dir("perms");
        for mode in [0o644, 0o640, 0o604, 0o660, 0o602] {
            let p = dir.join(format!("k{mode:o}"));
            write_key(&p, hex(&KEY).as_bytes(), mode);
            let err = SigningKey::from_file(&p).expect_err("group/other access");
            assert!(matches!(err, SigningError::Permissions { .. }), "{mode:o}");
            let msg = err.to_string();
            assert!(msg.contains("chmod 600"), "{msg}");
            assert!(!msg.contains(&hex(&KEY)), "{msg}");
        }
        let _ = fs::remove_dir_all(dir);
    }

    #[test]
    fn key_never_formatted() {
        let key = SigningKey::from_bytes(KEY);
        let config = SigningConfig {
            key: Arc::new(SigningKey::from_bytes(KEY)),
            link_id: 1,
            timestamps: Arc::new(
                TimestampStore::open(temp_dir("fmt").join("k.timestamp"), 1).expect("store"),
            ),
            sign_outgoing: true,
        };
        let decimal = format!("{KEY:?}");
        let needles = [
            hex(&KEY),
            hex(&KEY).to_uppercase(),
            decimal.clone(),
            "161, 178".into(),
        ];
        for text in [
            format!("{key:?}"),
            format!("{key:#?}"),
            format!("{config:?}"),
            format!("{config:#?}"),
        ] {
            for needle in &needles {
                assert!(!text.contains(needle.as_str()), "{text} leaks {needle}");
            }
            assert!(text.contains("<redacted>"), "{text}");
        }
        assert_eq!(format!("{key:?}"), "SigningKey(<redacted>)");
    }
}
