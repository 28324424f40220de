//! The lab's certificates for mTLS (`ptbd zenoh-config --tls`, rcgen): a CA, the router's
//! certificate for the host clients connect to, and one client certificate per user whose
//! common name is the user (the router's ACL matches it). Private keys are written mode 0600.

use std::path::{Path, PathBuf};

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};

use super::GenerateError;
use crate::integrity::signing::write_new;

/// The CA's certificate (every client's and the router's `root_ca_certificate`).
pub const CA_FILE: &str = "ca.pem";
/// The CA's private key: keep it off the hosts, to issue certificates later.
pub const CA_KEY_FILE: &str = "ca-key.pem";
/// The router's name among the certificates.
pub const ROUTER: &str = "router";

/// The certificate file of `name`.
pub fn cert_file(name: &str) -> String {
    format!("{name}.pem")
}

/// The private key file of `name`.
pub fn key_file(name: &str) -> String {
    format!("{name}-key.pem")
}

/// Writes the CA, the router's certificate (for the host of `router`, `host:port`) and one per
/// user of `users` into `out`; returns the paths written.
pub fn generate(out: &Path, router: &str, users: &[String]) -> Result<Vec<PathBuf>, GenerateError> {
    let ca_key = KeyPair::generate()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "ptbd lab CA");
    let ca_cert = ca.self_signed(&ca_key)?;
    let mut written = Vec::new();
    let mut write = |name: String, text: String, mode: u32| -> Result<(), GenerateError> {
        let path = out.join(name);
        write_new(&path, &text, mode)?;
        written.push(path);
        Ok(())
    };
    write(CA_FILE.into(), ca_cert.pem(), 0o644)?;
    write(CA_KEY_FILE.into(), ca_key.serialize_pem(), 0o600)?;
    let issuer = Issuer::new(ca, ca_key);
    let host = router.rsplit_once(':').map_or(router, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let subjects = std::iter::once((ROUTER, vec![host.to_owned()]))
        .chain(users.iter().map(|u| (u.as_str(), Vec::new())));
    for (name, alt_names) in subjects {
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(alt_names)?;
        params.distinguished_name.push(DnType::CommonName, name);
        let cert = params.signed_by(&key, &issuer)?;
        write(cert_file(name), cert.pem(), 0o644)?;
        write(key_file(name), key.serialize_pem(), 0o600)?;
    }
    Ok(written)
}
