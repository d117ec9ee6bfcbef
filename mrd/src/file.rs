//! The model file: a text header anyone can read with `head`, then a postcard body.
//!
//! Layout:
//! ```text
//! DRESSFLOW-MRD format=2 header_bytes=<H>\n
//! <H bytes of pretty JSON: Header>\n
//! <body_bytes bytes of postcard: MrdParams>
//! ```
//! The first line is parsed before anything else so that a file from a newer format is refused
//! by its version, not by a confusing parse error. The header carries the body's length and
//! FNV-1a hash, so truncation and corruption are told apart and named. The body holds the
//! training data and all parameters; the posterior is recomputed on load (one bound
//! evaluation), which keeps the file small and impossible to make inconsistent.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::matrix::Matrix;
use crate::params::MrdParams;
use crate::recipe::{PhaseReport, TrainConfig};

const MAGIC: &str = "DRESSFLOW-MRD";
/// The format this build writes and the newest it reads. Format 2 added the recipe's
/// `fixed_views`; a format-1 header has none and reads as `refreshed`, how it was trained.
pub const FORMAT_VERSION: u32 = 2;

/// Why a model file cannot be used.
#[derive(Debug, Error)]
pub enum ModelFileError {
    #[error("cannot access model file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a dressflow MRD model (it does not start with `{MAGIC}`); train one with `dressflow train`")]
    NotAModel { path: PathBuf },
    #[error(
        "{path} is in model format {found}, newer than the {supported} this dressflow reads; \
         upgrade dressflow or re-train the model with this version"
    )]
    NewerVersion {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
    #[error("{path} is truncated ({detail}); copy it again or re-train")]
    Truncated { path: PathBuf, detail: String },
    #[error("{path} is corrupt ({reason}); copy it again or re-train")]
    Corrupt { path: PathBuf, reason: String },
}

/// What the model is, readable without loading it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub format: String,
    pub format_version: u32,
    /// `dressflow-mrd <crate version>`.
    pub written_by: String,
    /// The final variational bound (ELBO) of the training data.
    pub bound: f64,
    /// Per view, GPy's `input_sensitivity` sf2 / l_q^2 (not normalised).
    pub ard: Vec<Vec<f64>>,
    /// How the latent space was started (`pca seed N` or `gpy json <file>`).
    pub init: String,
    pub seed: u64,
    /// `fnv1a64:<hex>` of the training arrays ([`data_hash`]).
    pub data_hash: String,
    pub rows: usize,
    /// View-0 column names (the joints), in column order, so users of the model can map
    /// joint states onto its columns whatever order it was trained in.
    pub joint_names: Vec<String>,
    pub phases: Vec<PhaseReport>,
    /// The recipe, last because it is the longest part.
    pub config: TrainConfig,
    pub body_bytes: u64,
    /// `fnv1a64:<hex>` of the body bytes.
    pub body_hash: String,
}

/// FNV-1a 64-bit: stable across platforms and versions, enough to tell data sets and
/// damaged bytes apart (this is an integrity check, not a security one).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Hash of training views: shapes and little-endian f64 entries, in view order.
pub fn data_hash(views: &[&Matrix]) -> String {
    let mut bytes = Vec::new();
    for y in views {
        bytes.extend((y.rows() as u64).to_le_bytes());
        bytes.extend((y.cols() as u64).to_le_bytes());
        bytes.extend(y.data().iter().flat_map(|v| v.to_le_bytes()));
    }
    format!("fnv1a64:{:016x}", fnv1a64(&bytes))
}

/// Writes `body` with `header` (whose format, version, body length and hash are filled in).
pub fn write(path: &Path, mut header: Header, body: &MrdParams) -> Result<(), ModelFileError> {
    let body = postcard::to_stdvec(body).expect("postcard serialises plain data");
    header.format = MAGIC.to_lowercase();
    header.format_version = FORMAT_VERSION;
    header.body_bytes = body.len() as u64;
    header.body_hash = format!("fnv1a64:{:016x}", fnv1a64(&body));
    let json = serde_json::to_string_pretty(&header).expect("the header is plain data");
    let mut out = format!(
        "{MAGIC} format={FORMAT_VERSION} header_bytes={}\n{json}\n",
        json.len()
    )
    .into_bytes();
    out.extend(body);
    std::fs::write(path, out).map_err(|source| ModelFileError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads and checks a model file.
pub fn read(path: &Path) -> Result<(Header, MrdParams), ModelFileError> {
    let bytes = std::fs::read(path).map_err(|source| ModelFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse(path, &bytes)
}

fn parse(path: &Path, bytes: &[u8]) -> Result<(Header, MrdParams), ModelFileError> {
    let corrupt = |reason: String| ModelFileError::Corrupt {
        path: path.to_owned(),
        reason,
    };
    if !bytes.starts_with(MAGIC.as_bytes()) {
        return Err(ModelFileError::NotAModel {
            path: path.to_owned(),
        });
    }
    let line_end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| truncated(path, "it ends inside the first line".into()))?;
    let first = std::str::from_utf8(&bytes[..line_end])
        .map_err(|_| corrupt("first line is not text".into()))?;
    let field = |name: &str| -> Option<u64> {
        first
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(name)?.strip_prefix('=')?.parse().ok())
    };
    let version =
        field("format").ok_or_else(|| corrupt(format!("first line `{first}` has no format=")))?;
    if version > u64::from(FORMAT_VERSION) {
        return Err(ModelFileError::NewerVersion {
            path: path.to_owned(),
            found: u32::try_from(version).unwrap_or(u32::MAX),
            supported: FORMAT_VERSION,
        });
    }
    let header_len = field("header_bytes")
        .ok_or_else(|| corrupt(format!("first line `{first}` has no header_bytes=")))?;
    let header_start = line_end + 1;
    let header_end = header_start.saturating_add(usize::try_from(header_len).unwrap_or(usize::MAX));
    if bytes.len() < header_end + 1 {
        return Err(truncated(
            path,
            format!("it ends inside the {header_len}-byte header"),
        ));
    }
    let header: Header = serde_json::from_slice(&bytes[header_start..header_end])
        .map_err(|e| corrupt(format!("header: {e}")))?;
    let body = &bytes[header_end + 1..];
    if (body.len() as u64) < header.body_bytes {
        return Err(truncated(
            path,
            format!("{} of {} body bytes", body.len(), header.body_bytes),
        ));
    }
    if body.len() as u64 > header.body_bytes {
        return Err(corrupt(format!(
            "{} bytes after the body",
            body.len() as u64 - header.body_bytes
        )));
    }
    let hash = format!("fnv1a64:{:016x}", fnv1a64(body));
    if hash != header.body_hash {
        return Err(corrupt(format!(
            "body hash {hash} differs from the header's {}",
            header.body_hash
        )));
    }
    let model: MrdParams = postcard::from_bytes(body).map_err(|e| corrupt(format!("body: {e}")))?;
    Ok((header, model))
}

fn truncated(path: &Path, detail: String) -> ModelFileError {
    ModelFileError::Truncated {
        path: path.to_owned(),
        detail,
    }
}
