//! What produced an output: the scene (its name and the SHA-256 of its text as read), and the
//! servo version and git commit of the build. Every run folder (`summary.json`, `run.mcap`'s
//! metadata), batch, shard and merge (`batch.json`) records it, so that results of different
//! experiments are never combined without an error.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The SHA-256 of a scene file's text, in hex (a provenance's `scene_sha256`).
pub fn scene_sha256(text: &[u8]) -> String {
    Sha256::digest(text)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The provenance of an output.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// The scene's `name`.
    pub scene: String,
    /// SHA-256 of the scene file's text as read (hex).
    pub scene_sha256: String,
    /// The servo version (`Cargo.toml`).
    pub servo_version: String,
    /// The git commit servo was built from ("-dirty" with local changes, "unknown" outside git).
    pub git_commit: String,
}

impl Provenance {
    /// What produced a run of `scene`: its name, the hash of its text, servo's version and commit.
    pub fn of(scene: &crate::scene::Scene) -> Self {
        Self {
            scene: scene.name.clone(),
            scene_sha256: scene_sha256(scene.source.as_bytes()),
            servo_version: env!("CARGO_PKG_VERSION").into(),
            git_commit: env!("SERVO_GIT_COMMIT").into(),
        }
    }

    /// The first field in which `other` differs, as `(field, ours, theirs)`.
    pub fn mismatch<'a>(&'a self, other: &'a Self) -> Option<(&'static str, &'a str, &'a str)> {
        [
            ("scene", &self.scene, &other.scene),
            ("scene_sha256", &self.scene_sha256, &other.scene_sha256),
            ("servo_version", &self.servo_version, &other.servo_version),
            ("git_commit", &self.git_commit, &other.git_commit),
        ]
        .into_iter()
        .find(|(_, a, b)| a != b)
        .map(|(f, a, b)| (f, a.as_str(), b.as_str()))
    }
}
