//! The graph's certificate authority and one certificate per principal, laid out so that each
//! machine gets a folder holding only its own keys:
//!
//! ```text
//! <dir>/ca/ca.crt, ca.key          the CA; ca.key never leaves this folder
//! <dir>/<machine>/ca.crt           trust anchor of the machine's sessions
//! <dir>/<machine>/<cn>.crt, .key   its nodes and `launcher@<machine>`
//! <dir>/operator/ca.crt, operator.crt, operator.key
//! ```
//!
//! Certificates carry both TLS usages because peers listen and connect. Their SANs
//! (`localhost`, `127.0.0.1`, `::1`, the machine name) only matter to a deployment that turns
//! `verify_name_on_connect` on; dressflow leaves it off (see [`crate::tls_config`]) and takes the
//! identity from the CN of a certificate signed by the graph's CA.

use std::{
    collections::BTreeMap,
    fs::{self, DirBuilder, OpenOptions},
    io::Write,
    os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt},
    path::{Path, PathBuf},
};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use rustls_pki_types::{CertificateDer, UnixTime};
use time::{Duration, OffsetDateTime};
use webpki::KeyUsage;

use crate::access::{AccessError, GraphAccess, Principal, LOCAL_MACHINE, OPERATOR};

/// The command people run to create the keys, named in errors.
pub const INIT_COMMAND: &str = "dressflow keys init";
const CA_DIR: &str = "ca";
const CA_CERT: &str = "ca.crt";
const CA_KEY: &str = "ca.key";
/// The key type of the CA and every certificate: ECDSA on P-256 (128-bit security, the usual
/// TLS 1.3 certificate key). rcgen's default, P-384, has no assembly in ring, and every QUIC
/// handshake signs and verifies with it: a replay's start-up opens about 15 links, which cost
/// about 0.1 s of CPU on P-384. Keys made before this stay P-384 until `keys init --force`.
static KEY_ALG: &rcgen::SignatureAlgorithm = &rcgen::PKCS_ECDSA_P256_SHA256;
/// Long enough to outlive a deployment, short enough that a lost key does not stay valid forever.
const VALIDITY_DAYS: i64 = 3650;

/// Key material that cannot be created or used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error(transparent)]
    Access(#[from] AccessError),
    #[error("node `{0}` is not in the graph the keys were made for: add it to the graph and run `{INIT_COMMAND} --force`")]
    UnknownNode(String),
    #[error("{path} already exists: pass `--force` to `{INIT_COMMAND}` to replace every key of the graph (then copy each machine's folder again)")]
    Exists { path: PathBuf },
    #[error("{path} is missing: run `{INIT_COMMAND}` (with `--force` if other keys exist), then copy the machine's folder here")]
    Missing { path: PathBuf },
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot generate the certificate of `{cn}`: {source}")]
    Generate { cn: String, source: rcgen::Error },
    #[error(
        "{path} is not a PEM certificate ({reason}): re-create it with `{INIT_COMMAND} --force`"
    )]
    BadCertificate { path: PathBuf, reason: String },
    #[error(
        "{path} is not a PEM private key ({reason}): re-create it with `{INIT_COMMAND} --force`"
    )]
    BadKey { path: PathBuf, reason: String },
    #[error("{path} is the certificate of `{found}`, expected `{expected}`: the folder holds another graph's or principal's keys; re-create them with `{INIT_COMMAND}`")]
    WrongName {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error("{path} is not a certificate that {ca} vouches for ({reason}): the keys come from different `{INIT_COMMAND}` runs; copy the folder again from one run")]
    NotSignedByCa {
        path: PathBuf,
        ca: PathBuf,
        reason: String,
    },
    #[error("{path} is not valid now (valid {not_before} to {not_after}): check the clock or re-create the keys with `{INIT_COMMAND} --force`")]
    NotValidNow {
        path: PathBuf,
        not_before: String,
        not_after: String,
    },
    #[error("{key} does not belong to {cert}: copy both from the same `{INIT_COMMAND}` run")]
    KeyMismatch { key: PathBuf, cert: PathBuf },
    #[error("{path} can be read by other users (mode {mode:o}): run `chmod 600 {path}`")]
    KeyReadable { path: PathBuf, mode: u32 },
}

/// The files one session presents and trusts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub principal: Principal,
    pub ca_certificate: PathBuf,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
}

impl Identity {
    /// The files of `who` in a machine's folder as `dressflow keys init` lays it out (the
    /// launcher hands its nodes their folder).
    pub fn in_folder(folder: &Path, who: &Principal) -> Identity {
        let [certificate, private_key] = leaf_files(folder, who);
        Identity {
            principal: who.clone(),
            ca_certificate: folder.join(CA_CERT),
            certificate,
            private_key,
        }
    }

    /// Checks the three files exist.
    pub fn check_present(&self) -> Result<(), KeyError> {
        for path in [&self.ca_certificate, &self.certificate, &self.private_key] {
            if !path.is_file() {
                return Err(KeyError::Missing { path: path.clone() });
            }
        }
        Ok(())
    }
}

/// A validated keys folder of one graph.
#[derive(Debug, Clone)]
pub struct KeyStore {
    dir: PathBuf,
    /// Node id → machine folder.
    machines: BTreeMap<String, String>,
}

impl KeyStore {
    /// The root folder (absolute).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The folder of a machine's launcher and nodes.
    pub fn machine_dir(&self, machine: &str) -> PathBuf {
        self.dir.join(machine)
    }

    /// The identity of `who`; its folder was validated when the store was opened.
    pub fn identity(&self, who: &Principal) -> Result<Identity, KeyError> {
        let folder = match who {
            Principal::Node(id) => match self.machines.get(id) {
                Some(machine) => self.dir.join(machine),
                None => return Err(KeyError::UnknownNode(id.clone())),
            },
            Principal::Launcher(machine) => self.dir.join(machine),
            Principal::Operator => self.dir.join(OPERATOR),
        };
        let id = Identity::in_folder(&folder, who);
        id.check_present()?;
        Ok(id)
    }
}

/// One folder of the layout: where it is, the machine name for the SANs, whose keys it holds.
struct Folder {
    path: PathBuf,
    machine: Option<String>,
    who: Vec<Principal>,
}

/// The folders `init_keys` writes: one per machine, and the console's.
fn layout(access: &GraphAccess, dir: &Path) -> Vec<Folder> {
    let mut folders: Vec<Folder> = access
        .machines()
        .into_iter()
        .map(|m| {
            let mut who: Vec<Principal> = access
                .nodes
                .iter()
                .filter(|n| n.machine() == m)
                .map(|n| Principal::Node(n.id.clone()))
                .collect();
            who.push(Principal::Launcher(m.clone()));
            Folder {
                path: dir.join(&m),
                machine: Some(m).filter(|m| m != LOCAL_MACHINE),
                who,
            }
        })
        .collect();
    folders.push(Folder {
        path: dir.join(OPERATOR),
        machine: None,
        who: vec![Principal::Operator],
    });
    folders
}

fn leaf_files(folder: &Path, who: &Principal) -> [PathBuf; 2] {
    let cn = who.common_name();
    [
        folder.join(format!("{cn}.crt")),
        folder.join(format!("{cn}.key")),
    ]
}

fn ca_common_name(graph: &str) -> String {
    format!("dressflow-{graph} CA")
}

fn absolute(dir: &Path) -> Result<PathBuf, KeyError> {
    std::path::absolute(dir).map_err(|source| KeyError::Io {
        what: "resolve",
        path: dir.to_path_buf(),
        source,
    })
}

fn store(access: &GraphAccess, dir: PathBuf) -> KeyStore {
    KeyStore {
        dir,
        machines: access
            .nodes
            .iter()
            .map(|n| (n.id.clone(), n.machine().to_string()))
            .collect(),
    }
}

/// The validity window of certificates made now: from a day back, so a peer whose clock is a
/// little behind still accepts fresh certificates.
fn validity() -> (OffsetDateTime, OffsetDateTime) {
    let now = OffsetDateTime::now_utc();
    (now - Duration::days(1), now + Duration::days(VALIDITY_DAYS))
}

/// Creates the CA and every principal's certificate under `dir`. Existing keys are an error
/// unless `force`, which replaces all of them (a new CA: every machine needs its folder again).
pub fn init_keys(access: &GraphAccess, dir: &Path, force: bool) -> Result<KeyStore, KeyError> {
    access.validate()?;
    let dir = absolute(dir)?;
    let folders = layout(access, &dir);
    let ca_dir = dir.join(CA_DIR);
    if !force {
        let mut planned = vec![ca_dir.join(CA_CERT), ca_dir.join(CA_KEY)];
        for f in &folders {
            planned.push(f.path.join(CA_CERT));
            planned.extend(f.who.iter().flat_map(|w| leaf_files(&f.path, w)));
        }
        if let Some(path) = planned.into_iter().find(|p| p.exists()) {
            return Err(KeyError::Exists { path });
        }
    }

    let (not_before, not_after) = validity();
    let ca_cn = ca_common_name(&access.graph);
    let ca_key = KeyPair::generate_for(KEY_ALG).map_err(|source| gen_error(&ca_cn, source))?;
    let mut ca_params = CertificateParams::default();
    ca_params
        .distinguished_name
        .push(DnType::CommonName, ca_cn.as_str());
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca_params.not_before = not_before;
    ca_params.not_after = not_after;
    let ca_pem = ca_params
        .self_signed(&ca_key)
        .map_err(|source| gen_error(&ca_cn, source))?
        .pem();
    write_dir(&dir)?;
    // The folder holds private keys: keep it out of any git repository it lands in.
    write_file(&dir.join(".gitignore"), "*\n", 0o644)?;
    write_dir(&ca_dir)?;
    write_file(&ca_dir.join(CA_CERT), &ca_pem, 0o644)?;
    write_file(&ca_dir.join(CA_KEY), &ca_key.serialize_pem(), 0o600)?;
    let issuer = Issuer::new(ca_params, ca_key);
    for f in &folders {
        write_dir(&f.path)?;
        write_file(&f.path.join(CA_CERT), &ca_pem, 0o644)?;
        for w in &f.who {
            issue(f, w, &ca_pem, &issuer)?;
        }
    }
    Ok(store(access, dir))
}

/// Writes the certificate and key of `who` (and the folder's trust anchor) into `folder`.
fn issue(
    folder: &Folder,
    who: &Principal,
    ca_pem: &str,
    issuer: &Issuer<'_, KeyPair>,
) -> Result<(), KeyError> {
    write_dir(&folder.path)?;
    let anchor = folder.path.join(CA_CERT);
    if !anchor.exists() {
        write_file(&anchor, ca_pem, 0o644)?;
    }
    let cn = who.common_name();
    let mut names = vec!["localhost".to_string(), "127.0.0.1".into(), "::1".into()];
    names.extend(folder.machine.clone());
    let mut params = CertificateParams::new(names).map_err(|source| gen_error(&cn, source))?;
    params
        .distinguished_name
        .push(DnType::CommonName, cn.as_str());
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.use_authority_key_identifier_extension = true;
    (params.not_before, params.not_after) = validity();
    let key = KeyPair::generate_for(KEY_ALG).map_err(|source| gen_error(&cn, source))?;
    let cert = params
        .signed_by(&key, issuer)
        .map_err(|source| gen_error(&cn, source))?;
    let [cert_path, key_path] = leaf_files(&folder.path, who);
    write_file(&cert_path, &cert.pem(), 0o644)?;
    write_file(&key_path, &key.serialize_pem(), 0o600)
}

/// Opens the keys under `dir`, creating them when there are none yet. Where the CA's private
/// key is present (the machine that ran `keys init`), certificates the graph needs but the
/// folder lacks (a node added since) are issued from it; elsewhere every folder present is
/// validated in full, and folders of other machines may be absent (each keeps its own).
pub fn ensure_keys(access: &GraphAccess, dir: &Path) -> Result<KeyStore, KeyError> {
    access.validate()?;
    let dir = absolute(dir)?;
    let folders = layout(access, &dir);
    let ca_dir = dir.join(CA_DIR);
    if !ca_dir.exists() && !folders.iter().any(|f| f.path.exists()) {
        return init_keys(access, &dir, false);
    }
    let ca_cn = ca_common_name(&access.graph);
    let root = ca_dir.join(CA_CERT);
    let root_pem = if ca_dir.exists() {
        let pem = read(&root)?;
        check_certificate(&root, &pem, &ca_cn, None)?;
        Some(pem)
    } else {
        None
    };
    let ca_key = ca_dir.join(CA_KEY);
    let issuer = match &root_pem {
        Some(pem) if ca_key.exists() => {
            let key_pem = String::from_utf8(read(&ca_key)?).unwrap_or_default();
            let key = KeyPair::from_pem(&key_pem).map_err(|e| KeyError::BadKey {
                path: ca_key.clone(),
                reason: e.to_string(),
            })?;
            let pem = String::from_utf8_lossy(pem).into_owned();
            let issuer =
                Issuer::from_ca_cert_pem(&pem, key).map_err(|e| KeyError::BadCertificate {
                    path: root.clone(),
                    reason: e.to_string(),
                })?;
            Some((pem, issuer))
        }
        _ => None,
    };
    for f in &folders {
        if !f.path.exists() && issuer.is_none() {
            continue;
        }
        if let Some((pem, issuer)) = &issuer {
            for w in &f.who {
                if leaf_files(&f.path, w).iter().any(|p| !p.exists()) {
                    issue(f, w, pem, issuer)?;
                }
            }
        }
        let ca_path = f.path.join(CA_CERT);
        let ca_pem = read(&ca_path)?;
        check_certificate(&ca_path, &ca_pem, &ca_cn, None)?;
        if root_pem.as_ref().is_some_and(|r| *r != ca_pem) {
            return Err(KeyError::NotSignedByCa {
                path: ca_path,
                ca: root.clone(),
                reason: "a different CA".into(),
            });
        }
        for w in &f.who {
            let [cert_path, key_path] = leaf_files(&f.path, w);
            let cert_pem = read(&cert_path)?;
            let spki = check_certificate(
                &cert_path,
                &cert_pem,
                &w.common_name(),
                Some((&ca_path, &ca_pem)),
            )?;
            check_key(&key_path, &cert_path, &spki)?;
        }
    }
    Ok(store(access, dir))
}

fn gen_error(cn: &str, source: rcgen::Error) -> KeyError {
    KeyError::Generate {
        cn: cn.to_string(),
        source,
    }
}

fn read(path: &Path) -> Result<Vec<u8>, KeyError> {
    fs::read(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => KeyError::Missing {
            path: path.to_path_buf(),
        },
        _ => KeyError::Io {
            what: "read",
            path: path.to_path_buf(),
            source,
        },
    })
}

fn write_dir(path: &Path) -> Result<(), KeyError> {
    DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(path)
        .map_err(|source| KeyError::Io {
            what: "create folder",
            path: path.to_path_buf(),
            source,
        })
}

/// Writes a new file created with `mode`, so a key is never readable by others, not even
/// briefly; an existing file (only reached with `force`) is removed first for the same reason.
fn write_file(path: &Path, contents: &str, mode: u32) -> Result<(), KeyError> {
    let io = |what| {
        move |source| KeyError::Io {
            what,
            path: path.to_path_buf(),
            source,
        }
    };
    match fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io("replace")(e)),
        _ => {}
    }
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(io("create"))?;
    file.write_all(contents.as_bytes()).map_err(io("write"))?;
    file.sync_all().map_err(io("write"))
}

/// Checks a PEM certificate's CN, validity and (for leaves) chain to the CA; returns its raw
/// public key so the private key can be matched against it.
fn check_certificate(
    path: &Path,
    pem: &[u8],
    expected_cn: &str,
    issuer: Option<(&Path, &[u8])>,
) -> Result<Vec<u8>, KeyError> {
    let bad = |reason: String| KeyError::BadCertificate {
        path: path.to_path_buf(),
        reason,
    };
    let (_, block) = x509_parser::pem::parse_x509_pem(pem).map_err(|e| bad(e.to_string()))?;
    let cert = block.parse_x509().map_err(|e| bad(e.to_string()))?;
    let cn = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|c| c.as_str().ok())
        .unwrap_or("");
    if cn != expected_cn {
        return Err(KeyError::WrongName {
            path: path.to_path_buf(),
            found: cn.to_string(),
            expected: expected_cn.to_string(),
        });
    }
    if !cert.validity().is_valid() {
        return Err(KeyError::NotValidNow {
            path: path.to_path_buf(),
            not_before: cert.validity().not_before.to_string(),
            not_after: cert.validity().not_after.to_string(),
        });
    }
    if let Some((ca_path, ca_pem)) = issuer {
        let (_, ca_block) =
            x509_parser::pem::parse_x509_pem(ca_pem).map_err(|e| KeyError::BadCertificate {
                path: ca_path.to_path_buf(),
                reason: e.to_string(),
            })?;
        verify_chain(path, &block.contents, ca_path, &ca_block.contents)?;
    }
    Ok(cert.public_key().subject_public_key.data.to_vec())
}

/// Verifies `leaf` against the CA as rustls does on a link, for both TLS usages.
fn verify_chain(path: &Path, leaf: &[u8], ca_path: &Path, ca: &[u8]) -> Result<(), KeyError> {
    let untrusted = |reason: String| KeyError::NotSignedByCa {
        path: path.to_path_buf(),
        ca: ca_path.to_path_buf(),
        reason,
    };
    let ca = CertificateDer::from(ca);
    let anchor = webpki::anchor_from_trusted_cert(&ca).map_err(|e| KeyError::BadCertificate {
        path: ca_path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let leaf = CertificateDer::from(leaf);
    let cert = webpki::EndEntityCert::try_from(&leaf).map_err(|e| untrusted(e.to_string()))?;
    for usage in [KeyUsage::server_auth(), KeyUsage::client_auth()] {
        cert.verify_for_usage(
            webpki::ALL_VERIFICATION_ALGS,
            std::slice::from_ref(&anchor),
            &[],
            UnixTime::now(),
            usage,
            None,
            None,
        )
        .map_err(|e| untrusted(e.to_string()))?;
    }
    Ok(())
}

/// Checks a private key is private to its owner and belongs to the certificate.
fn check_key(path: &Path, cert_path: &Path, public_key: &[u8]) -> Result<(), KeyError> {
    let meta = fs::metadata(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => KeyError::Missing {
            path: path.to_path_buf(),
        },
        _ => KeyError::Io {
            what: "inspect",
            path: path.to_path_buf(),
            source,
        },
    })?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(KeyError::KeyReadable {
            path: path.to_path_buf(),
            mode,
        });
    }
    let pem = String::from_utf8(read(path)?).map_err(|e| KeyError::BadKey {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let key = KeyPair::from_pem(&pem).map_err(|e| KeyError::BadKey {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    if key.public_key_raw() != public_key {
        return Err(KeyError::KeyMismatch {
            key: path.to_path_buf(),
            cert: cert_path.to_path_buf(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::dressflow_graph;

    fn tempdir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("dressflow-keys-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn each_machine_folder_holds_only_its_own_keys() {
        let dir = tempdir("layout");
        let g = dressflow_graph();
        init_keys(&g, &dir, false).unwrap();
        assert_eq!(
            files(&dir),
            [".gitignore", "baxter-pc", "ca", "operator", "whill-pi"]
        );
        assert_eq!(fs::read_to_string(dir.join(".gitignore")).unwrap(), "*\n");
        assert_eq!(files(&dir.join("ca")), ["ca.crt", "ca.key"]);
        assert_eq!(
            files(&dir.join("whill-pi")),
            [
                "ca.crt",
                "launcher@whill-pi.crt",
                "launcher@whill-pi.key",
                "whill-bridge.crt",
                "whill-bridge.key"
            ]
        );
        let baxter = files(&dir.join("baxter-pc"));
        assert!(baxter.contains(&"safety-gate.key".to_string()));
        assert!(!baxter
            .iter()
            .any(|f| f.starts_with("whill-bridge") || f == "ca.key"));
        assert_eq!(
            files(&dir.join("operator")),
            ["ca.crt", "operator.crt", "operator.key"]
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn private_keys_are_0600_and_certificates_public() {
        let dir = tempdir("modes");
        init_keys(&dressflow_graph(), &dir, false).unwrap();
        for folder in ["ca", "baxter-pc", "whill-pi", "operator"] {
            for f in files(&dir.join(folder)) {
                let mode = fs::metadata(dir.join(folder).join(&f))
                    .unwrap()
                    .permissions()
                    .mode()
                    & 0o777;
                let want = if f.ends_with(".key") { 0o600 } else { 0o644 };
                assert_eq!(mode, want, "{folder}/{f}");
            }
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn existing_keys_are_kept_unless_forced_and_validated_on_use() {
        let dir = tempdir("ensure");
        let g = dressflow_graph();
        let store = ensure_keys(&g, &dir).unwrap();
        let gate = store
            .identity(&Principal::Node("safety-gate".into()))
            .unwrap();
        assert_eq!(gate.certificate, dir.join("baxter-pc/safety-gate.crt"));
        let before = fs::read(&gate.certificate).unwrap();
        // Opening again loads the same keys.
        ensure_keys(&g, &dir).unwrap();
        assert_eq!(fs::read(&gate.certificate).unwrap(), before);
        assert!(matches!(
            init_keys(&g, &dir, false),
            Err(KeyError::Exists { .. })
        ));

        // A machine keeps only its folder: the others' absence is fine, its own files are not.
        fs::remove_dir_all(dir.join("ca")).unwrap();
        fs::remove_dir_all(dir.join("whill-pi")).unwrap();
        let store = ensure_keys(&g, &dir).unwrap();
        let err = store
            .identity(&Principal::Launcher("whill-pi".into()))
            .unwrap_err();
        assert!(
            err.to_string().contains("whill-pi/ca.crt is missing"),
            "{err}"
        );
        assert!(err.to_string().contains(INIT_COMMAND), "{err}");
        fs::remove_file(&gate.private_key).unwrap();
        let err = ensure_keys(&g, &dir).unwrap_err();
        assert!(
            matches!(&err, KeyError::Missing { path } if *path == gate.private_key),
            "{err}"
        );

        // A key readable by others, or from another run, is refused.
        init_keys(&g, &dir, true).unwrap();
        fs::set_permissions(&gate.private_key, fs::Permissions::from_mode(0o644)).unwrap();
        let err = ensure_keys(&g, &dir).unwrap_err();
        assert!(matches!(err, KeyError::KeyReadable { .. }), "{err}");
        fs::set_permissions(&gate.private_key, fs::Permissions::from_mode(0o600)).unwrap();
        let other = tempdir("ensure-other");
        init_keys(&g, &other, false).unwrap();
        fs::copy(
            other.join("baxter-pc/recorder.crt"),
            dir.join("baxter-pc/recorder.crt"),
        )
        .unwrap();
        assert!(matches!(
            ensure_keys(&g, &dir),
            Err(KeyError::NotSignedByCa { .. })
        ));
        fs::remove_dir_all(&dir).unwrap();
        fs::remove_dir_all(&other).unwrap();
    }
}
