//! ed25519 keys and signatures of manifests (`ed25519-dalek`). Keys are PKCS#8 PEM files (the
//! private key `signing-key.pem`, mode 0600; the public key `public-key.pem`), as OpenSSL
//! writes and reads them; a signature is the hex of its 64 bytes.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use ed25519_dalek::pkcs8::spki::der::pem::LineEnding;
use ed25519_dalek::pkcs8::{DecodePrivateKey, DecodePublicKey, EncodePrivateKey, EncodePublicKey};
use ed25519_dalek::{Signature, Signer, SigningKey, Verifier, VerifyingKey};

/// The private key's file that `ptbd keygen` writes.
pub const PRIVATE_KEY_FILE: &str = "signing-key.pem";
/// The public key's file that `ptbd keygen` writes.
pub const PUBLIC_KEY_FILE: &str = "public-key.pem";

/// Why a key could not be made, written or read, or a signature does not hold.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The OS gave no random numbers for a new key.
    #[error("no random numbers from the OS: {0}")]
    Random(getrandom::Error),
    /// A key file could not be created (it may exist) or written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The key directory could not be created.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// `ptbd keygen` never replaces a key file.
    #[error("{} exists: a key is never replaced (remove it, or choose another --out)", path.display())]
    Exists {
        /// The file that exists.
        path: PathBuf,
    },
    /// A new key could not be encoded as PEM.
    #[error("cannot encode the {which} key: {message}")]
    Encode {
        /// `private` or `public`.
        which: &'static str,
        /// The encoder's message.
        message: String,
    },
    /// A key file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// A key file holds no ed25519 key of the kind asked for.
    #[error("{}: not an ed25519 {kind} (`ptbd keygen` writes one): {message}", path.display())]
    NotAKey {
        /// The file.
        path: PathBuf,
        /// `private key in PKCS#8 PEM` or `public key in PEM`.
        kind: &'static str,
        /// The decoder's message.
        message: String,
    },
    /// The signature is not 64 bytes of hex.
    #[error("not a signature: 128 hex digits expected")]
    NotASignature,
    /// The signature is not the key's of the message.
    #[error("the signature is not the key's signature of manifest.json")]
    Mismatch,
}

/// A new key pair from the OS's CSPRNG.
pub fn generate() -> Result<SigningKey, SigningError> {
    let mut seed = [0u8; 32];
    getrandom::getrandom(&mut seed).map_err(SigningError::Random)?;
    Ok(SigningKey::from_bytes(&seed))
}

/// Writes `text` to a new file `path` (never over an existing one) with `mode`.
pub fn write_new(path: &Path, text: &str, mode: u32) -> Result<(), SigningError> {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .and_then(|mut f| f.write_all(text.as_bytes()).and_then(|()| f.sync_all()))
        .map_err(|source| SigningError::Write {
            path: path.to_path_buf(),
            source,
        })
}

/// `ptbd keygen --out DIR`: a new key pair as `DIR/signing-key.pem` (0600) and
/// `DIR/public-key.pem`; refuses to replace either. Returns their paths.
pub fn keygen(dir: &Path) -> Result<(PathBuf, PathBuf), SigningError> {
    std::fs::create_dir_all(dir).map_err(|source| SigningError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let (private, public) = (dir.join(PRIVATE_KEY_FILE), dir.join(PUBLIC_KEY_FILE));
    for path in [&private, &public] {
        if path.exists() {
            return Err(SigningError::Exists { path: path.clone() });
        }
    }
    let key = generate()?;
    let private_pem = key
        .to_pkcs8_pem(LineEnding::LF)
        .map_err(|e| SigningError::Encode {
            which: "private",
            message: e.to_string(),
        })?;
    let public_pem = key
        .verifying_key()
        .to_public_key_pem(LineEnding::LF)
        .map_err(|e| SigningError::Encode {
            which: "public",
            message: e.to_string(),
        })?;
    write_new(&private, &private_pem, 0o600)?;
    write_new(&public, &public_pem, 0o644)?;
    Ok((private, public))
}

/// Reads a private key (PKCS#8 PEM).
pub fn load_signing_key(path: &Path) -> Result<SigningKey, SigningError> {
    let text = read_key(path)?;
    SigningKey::from_pkcs8_pem(&text).map_err(|e| SigningError::NotAKey {
        path: path.to_path_buf(),
        kind: "private key in PKCS#8 PEM",
        message: e.to_string(),
    })
}

fn read_key(path: &Path) -> Result<String, SigningError> {
    std::fs::read_to_string(path).map_err(|source| SigningError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a public key (PKCS#8 / SPKI PEM).
pub fn load_public_key(path: &Path) -> Result<VerifyingKey, SigningError> {
    let text = read_key(path)?;
    VerifyingKey::from_public_key_pem(&text).map_err(|e| SigningError::NotAKey {
        path: path.to_path_buf(),
        kind: "public key in PEM",
        message: e.to_string(),
    })
}

/// The signature of `message`, hex.
pub fn sign(key: &SigningKey, message: &[u8]) -> String {
    hex::encode(key.sign(message).to_bytes())
}

/// Whether `signature` (hex, as [`sign`] writes it) is `key`'s of `message`; the error says
/// what is wrong.
pub fn check(key: &VerifyingKey, message: &[u8], signature: &str) -> Result<(), SigningError> {
    let bytes: [u8; 64] = hex::decode(signature.trim())
        .ok()
        .and_then(|b| b.try_into().ok())
        .ok_or(SigningError::NotASignature)?;
    key.verify(message, &Signature::from_bytes(&bytes))
        .map_err(|_| SigningError::Mismatch)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signature_holds_for_its_message_and_key_only() {
        let key = generate().unwrap();
        let other = generate().unwrap();
        let signature = sign(&key, b"manifest");
        assert_eq!(signature.len(), 128);
        check(&key.verifying_key(), b"manifest", &signature).unwrap();
        assert!(matches!(
            check(&key.verifying_key(), b"manifesT", &signature),
            Err(SigningError::Mismatch)
        ));
        assert!(check(&other.verifying_key(), b"manifest", &signature).is_err());
        assert!(check(&key.verifying_key(), b"manifest", "00")
            .unwrap_err()
            .to_string()
            .contains("128 hex digits"));
    }

    #[test]
    fn keygen_writes_a_private_key_only_its_owner_reads_and_never_replaces_one() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("ptbd-keygen-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (private, public) = keygen(&dir).unwrap();
        let mode = std::fs::metadata(&private).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let key = load_signing_key(&private).unwrap();
        assert_eq!(load_public_key(&public).unwrap(), key.verifying_key());
        assert!(matches!(keygen(&dir), Err(SigningError::Exists { .. })));
        assert!(keygen(&dir)
            .unwrap_err()
            .to_string()
            .contains("never replaced"));
        assert!(load_public_key(&private)
            .unwrap_err()
            .to_string()
            .contains("public key"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
