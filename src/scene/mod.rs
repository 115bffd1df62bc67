//! Scenes: loading and validating a TOML scene file into a [`Scene`].
//!
//! Every rule a scene must satisfy is checked here, and every failure is a [`SceneError`]
//! that names the file, line, column and field.

mod build;
mod error;
mod imaging;
mod layout;
mod spec;
pub mod vary;

pub use crate::model::{Feature, Noise, Plane};
pub use error::{FieldPath, SceneError, Seg};
pub use spec::SceneSpec;
pub use vary::Varied;

use crate::control::ControlParams;
use crate::geometry::Pose;
use crate::model::{BelievedCamera, PlaneLabel, RobotParams, SensorKind, Taught, TrueCamera};
use crate::vision::VisionParams;
use crate::world::{EsmTracker, KltTracker, Sensor, SyntheticTracker, World};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

/// Fewest features a plane needs for a homography.
pub const MIN_PLANE_FEATURES: usize = 4;

/// Largest scene file read, bytes.
pub const MAX_SCENE_BYTES: u64 = 16 << 20;

#[derive(Debug, Clone, Copy, PartialEq)]
/// The `[stop]` table: a run converges when both errors are below these.
pub struct Stop {
    /// Translation error, metres.
    pub translation: f64,
    /// Rotation error, degrees.
    pub rotation_deg: f64,
}

/// The `[batch]` table: how random starts are drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchSpec {
    /// Half-widths of the box of position offsets, metres (camera frame of the centre pose).
    pub position_box: [f64; 3],
    /// Largest rotation from the centre pose, degrees (uniform axis, uniform angle).
    pub max_rotation_deg: f64,
    /// Draw around `[start]` instead of `[goal]`.
    pub around_start: bool,
    /// Every plane must be in view at the start (`servo batch` draws again until it is);
    /// otherwise one suffices.
    pub all_planes_visible: bool,
    /// `[batch.vary]`: the parameters drawn anew for every run.
    pub vary: Vec<Varied>,
}

impl Default for BatchSpec {
    fn default() -> Self {
        Self {
            position_box: [0.2, 0.15, 0.2],
            max_rotation_deg: 30.0,
            around_start: false,
            all_planes_visible: false,
            vary: Vec::new(),
        }
    }
}

/// A validated scene: everything a run needs. Its fields are read through its methods and
/// changed only by those that keep it valid ([`Scene::with`], [`Scene::with_start`],
/// [`Scene::with_seed`]), so no value the file validation refuses reaches a run.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The scene's name (its run folders are `runs/<name>/...`).
    pub(crate) name: String,
    /// The camera the world is seen through (`[camera]`).
    pub(crate) camera: TrueCamera,
    /// The camera the laws believe in (`[calibration]`; the true one without).
    pub(crate) believed: BelievedCamera,
    /// The camera's pose in the frame the laws command (`[calibration] hand_eye`,
    /// `tool_from_camera`); `None` when they coincide.
    pub(crate) hand_eye: Option<Pose>,
    /// How the commanded twist is executed (`[robot]`); `None`: at once, exactly.
    pub(crate) robot: Option<RobotParams>,
    /// Goal camera pose in the world frame.
    pub(crate) world_from_goal: Pose,
    /// Start camera pose in the world frame.
    pub(crate) world_from_start: Pose,
    /// The planes, in file order.
    pub(crate) planes: Vec<Plane>,
    /// All features, plane by plane in file order.
    pub(crate) features: Vec<Feature>,
    /// What the laws know of the planes: names and features.
    pub(crate) labels: Vec<PlaneLabel>,
    /// Every plane's normal in the goal frame (taught under `goal_normal = "truth"`).
    pub(crate) goal_normals: Vec<Vector3<f64>>,
    /// Every feature's depth in the goal frame (taught under `ibvs_depth = "goal-truth"`).
    pub(crate) goal_depths: Vec<f64>,
    /// The tracker's noise (`[noise]`).
    pub(crate) noise: Noise,
    /// `[control]`.
    pub(crate) control: ControlParams,
    /// `[stop]`.
    pub(crate) stop: Stop,
    /// `[weights]` and `[vision]`.
    pub(crate) vision: VisionParams,
    /// `[batch]`: how `servo batch` draws its random starts.
    pub(crate) batch: BatchSpec,
    /// What measures the features (`[sensor]`).
    pub(crate) sensor: SensorKind,
    /// The folder the scene file is in (its texture files are found from there).
    pub(crate) dir: PathBuf,
    /// The TOML text the scene was read from (copied into each run folder as `scene.toml`).
    pub(crate) source: String,
}

impl Scene {
    /// The scene's name (its run folders are `runs/<name>/...`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The camera the world is seen through (`[camera]`).
    pub fn true_camera(&self) -> &TrueCamera {
        &self.camera
    }

    /// The camera the laws and estimators believe in (`[calibration]`; the true one without).
    pub fn believed_camera(&self) -> &BelievedCamera {
        &self.believed
    }

    /// The camera's pose in the frame the laws command (`tool_from_camera`, `[calibration]
    /// hand_eye`), `None` when they coincide.
    pub fn hand_eye(&self) -> Option<&Pose> {
        self.hand_eye.as_ref()
    }

    /// How the commanded twist is executed (`[robot]`), `None` when at once and exactly.
    pub fn robot(&self) -> Option<&RobotParams> {
        self.robot.as_ref()
    }

    /// The goal camera pose in the world frame, `world_from_goal`.
    pub fn world_from_goal(&self) -> &Pose {
        &self.world_from_goal
    }

    /// The start camera pose in the world frame.
    pub fn world_from_start(&self) -> &Pose {
        &self.world_from_start
    }

    /// The planes, in file order.
    pub fn planes(&self) -> &[Plane] {
        &self.planes
    }

    /// All features, plane by plane in file order.
    pub fn features(&self) -> &[Feature] {
        &self.features
    }

    /// What the laws know of the planes: their names and features, not their geometry.
    pub fn plane_labels(&self) -> &[PlaneLabel] {
        &self.labels
    }

    /// The truth this scene's options hand to its laws ([`Taught`]).
    pub fn taught(&self) -> Taught<'_> {
        use crate::vision::goal_normal::GoalNormalMode;
        Taught {
            goal_normals: (self.vision.goal_normal == GoalNormalMode::Truth)
                .then_some(&self.goal_normals[..]),
            goal_depths: (self.control.ibvs_depth == crate::control::IbvsDepth::GoalTruth)
                .then_some(&self.goal_depths[..]),
        }
    }

    /// The tracker's noise (`[noise]`).
    pub fn noise(&self) -> Noise {
        self.noise
    }

    /// `[control]`.
    pub fn control(&self) -> &ControlParams {
        &self.control
    }

    /// `[stop]`.
    pub fn stop(&self) -> Stop {
        self.stop
    }

    /// `[weights]` and `[vision]`.
    pub fn vision(&self) -> VisionParams {
        self.vision
    }

    /// `[batch]`: how `servo batch` draws its random starts.
    pub fn batch(&self) -> &BatchSpec {
        &self.batch
    }

    /// The TOML text the scene was read from (with [`Scene::with`]'s changes), copied into
    /// each run folder as `scene.toml`.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The same scene starting from `start` (a batch's drawn start, a test's pose): any
    /// finite pose; whether the camera sees a plane from it is the run's to find out.
    pub fn with_start(&self, start: Pose) -> Result<Scene, SceneError> {
        let finite = start.translation.vector.iter().all(|v| v.is_finite())
            && start.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(SceneError::edit(
                &self.name,
                "start",
                format!("a start pose must be finite, got {start:?}"),
            ));
        }
        Ok(Scene {
            world_from_start: start,
            ..self.clone()
        })
    }

    /// The same scene with the noise seed `seed` (every seed is valid).
    pub fn with_seed(&self, seed: u64) -> Scene {
        let mut scene = self.clone();
        scene.noise.seed = seed;
        scene
    }

    /// The scene with `changes` (TOML, e.g. `"[noise]\npixel_sigma = 0.0"`) written over its
    /// file's text, read and validated again as a file is: a table's keys are set one by one,
    /// an array of tables (`[[plane]]`) is replaced whole. The start and seed set by
    /// [`Scene::with_start`] and [`Scene::with_seed`] are kept unless `changes` sets them. An
    /// invalid result is a [`SceneError`] located in the changed text.
    pub fn with(&self, changes: &str) -> Result<Scene, SceneError> {
        let path = PathBuf::from(format!("{} (changed)", self.name));
        let mut doc: toml_edit::DocumentMut = self
            .source
            .parse()
            .map_err(|e: toml_edit::TomlError| SceneError::edit(&self.name, "", e.to_string()))?;
        let overlay: toml_edit::DocumentMut =
            changes.parse().map_err(|e: toml_edit::TomlError| {
                SceneError::at(
                    &path,
                    changes,
                    e.span().unwrap_or(0..0),
                    String::new(),
                    clean(e.message()),
                )
            })?;
        merge(doc.as_table_mut(), overlay.as_table());
        let text = doc.to_string();
        let mut scene = Scene::parse_named(&path, &text, self.name.clone(), &self.dir)?;
        let set = |table: &str, key: &str| {
            overlay
                .get(table)
                .and_then(|t| t.as_table_like())
                .is_some_and(|t| t.contains_key(key) || key.is_empty())
        };
        if !set("start", "") {
            scene.world_from_start = self.world_from_start;
        }
        if !set("noise", "seed") {
            scene.noise.seed = self.noise.seed;
        }
        Ok(scene)
    }

    /// The world of this scene: what its camera sees from any pose.
    pub fn world(&self) -> World {
        World::new(self.camera, &self.planes, &self.features)
    }

    /// What measures this scene's features (`[sensor]`).
    pub fn sensor_kind(&self) -> &SensorKind {
        &self.sensor
    }

    /// Whether its features are measured on rendered images (`[sensor] kind = "klt"` or
    /// `"esm"`).
    pub fn on_images(&self) -> bool {
        self.sensor.on_images()
    }

    /// The sensor this scene's runs measure with, seeded by `[noise] seed`: the synthetic
    /// tracker of `[noise]`, or the image trackers of `[sensor] kind = "klt"` and `"esm"` (a new sensor is
    /// one implementation of [`Sensor`] and its arm here).
    pub fn sensor(&self) -> Box<dyn Sensor> {
        match self.sensor {
            SensorKind::Points => Box::new(SyntheticTracker::new(self.noise, self.features.len())),
            SensorKind::Klt(params) => Box::new(KltTracker::new(
                self.camera,
                &self.planes,
                self.features.len(),
                params,
                self.setup().image_period_s,
                self.noise.seed,
            )),
            SensorKind::Esm(params) => Box::new(EsmTracker::new(
                self.camera,
                &self.planes,
                self.features.len(),
                params,
                self.setup().image_period_s,
                self.noise.seed,
            )),
        }
    }

    /// What this scene's laws are built from ([`crate::control::make_controller`]).
    pub fn setup(&self) -> crate::control::Setup<'_> {
        crate::control::Setup {
            camera: self.believed,
            planes: &self.labels,
            control: &self.control,
            vision: self.vision,
            taught: self.taught(),
            image_period_s: self.control.dt * self.robot.map_or(1, |r| r.camera_every) as f64,
        }
    }

    /// A renderer of this scene's planes through its camera.
    pub fn renderer(&self) -> crate::world::Renderer {
        crate::world::Renderer::new(self.camera, &self.planes)
    }

    /// Reads and validates a scene file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        use std::io::Read;
        let file = std::fs::File::open(path).map_err(|e| {
            SceneError::unreadable(path, format!("cannot read the scene file: {e}"))
        })?;
        // Read at most one byte past the cap: `/dev/zero` or a huge file is refused, not read.
        let mut bytes = Vec::new();
        file.take(MAX_SCENE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| {
                SceneError::unreadable(path, format!("cannot read the scene file: {e}"))
            })?;
        if bytes.len() as u64 > MAX_SCENE_BYTES {
            return Err(SceneError::unreadable(
                path,
                format!(
                    "the scene file is larger than {} MB: a scene lists its planes and features \
                     by rule (grid, random), not one by one",
                    MAX_SCENE_BYTES >> 20
                ),
            ));
        }
        let text = String::from_utf8(bytes).map_err(|e| {
            SceneError::unreadable(
                path,
                format!(
                    "the scene file is not UTF-8 text (byte {})",
                    e.utf8_error().valid_up_to()
                ),
            )
        })?;
        Self::parse(path, &text)
    }

    /// Parses and validates scene text; `path` names it in errors, and its file name is the
    /// scene's name unless the text sets `name`.
    pub fn parse(path: &Path, text: &str) -> Result<Self, SceneError> {
        let default_name = path
            .file_stem()
            .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
        let dir = path.parent().unwrap_or(Path::new(""));
        Self::parse_named(path, text, default_name, dir)
    }

    /// [`Scene::parse`] with `default_name` for a text without `name`, its files found in
    /// `dir`.
    fn parse_named(
        path: &Path,
        text: &str,
        default_name: String,
        dir: &Path,
    ) -> Result<Self, SceneError> {
        let doc = toml_edit::ImDocument::parse(text).map_err(|e| {
            SceneError::at(
                path,
                text,
                e.span().unwrap_or(0..0),
                String::new(),
                clean(e.message()),
            )
        })?;
        let spec: SceneSpec = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            // A type error's span is the value's: name its field.
            SceneError::at(
                path,
                text,
                span.clone(),
                error::field_at(&doc, span.start),
                clean(e.message()),
            )
        })?;
        let fail = |field: FieldPath, message: String| {
            SceneError::at(
                path,
                text,
                error::locate(&doc, &field),
                field.to_string(),
                message,
            )
        };
        let mut scene = build::build(spec, default_name, dir)
            .map_err(|(field, message)| fail(field, message))?;
        scene.source = text.to_string();
        Ok(scene)
    }
}

/// Writes `overlay` over `base`: a table's entries one by one (recursively), anything else
/// (values, arrays of tables) replaced whole.
fn merge(base: &mut toml_edit::Table, overlay: &toml_edit::Table) {
    for (key, item) in overlay.iter() {
        match (base.get_mut(key), item) {
            (Some(toml_edit::Item::Table(b)), toml_edit::Item::Table(o)) => merge(b, o),
            // A table written over an inline one (`[camera.distortion]` over `distortion =
            // { ... }`) sets its keys one by one too.
            (
                Some(toml_edit::Item::Value(toml_edit::Value::InlineTable(b))),
                toml_edit::Item::Table(o),
            ) => {
                for (k, v) in o.iter() {
                    if let Some(v) = v.as_value() {
                        b.insert(k, v.clone());
                    }
                }
            }
            _ => {
                base.insert(key, item.clone());
            }
        }
    }
}

/// Strips the trailing newline toml puts on its messages.
fn clean(message: &str) -> String {
    message.trim_end().to_string()
}

/// Most features a plane may ask for (`grid` nx x ny, `random`, `points`).
pub const MAX_PLANE_FEATURES: usize = 10_000;

/// Most features a scene may have.
pub const MAX_FEATURES: usize = 100_000;

/// Most planes a scene may have: the visibility test prepares every pair of planes once a
/// step (which polygon may hide which plane's features), so a step grows with their square.
pub const MAX_PLANES: usize = 1024;

/// Largest distance a scene's draws and depths may span, metres (1000 km: beyond any servo
/// task, and far from where sampling ranges and the speed limits derived from it overflow).
pub const MAX_DISTANCE_M: f64 = 1e6;

/// Largest image side, pixels.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Most pixels of an image (4096 x 4096): the rendered view holds 5 bytes a pixel, and 24 more
/// through a distorting lens (each pixel's ray), 470 MB at the cap.
pub const MAX_IMAGE_PIXELS: u64 = 4096 * 4096;

/// Longest control period, seconds: a servo loop runs at a few Hz or faster.
pub const MAX_DT: f64 = 1.0;

/// Longest scene or plane name.
pub const MAX_NAME: usize = 64;

/// Why `name` breaks the name rule, or `None`: 1 to [`MAX_NAME`] ASCII letters, digits, `-`,
/// `_` or `.`, not beginning with `-` or `.`. The scene's name is a folder name; a plane's goes
/// raw into CSV cells and MCAP strings (a leading `=`, `+`, `-` or `@` would make a spreadsheet
/// read a formula). A law written outside the crate is named by the same rule (its name is its
/// run folder's and a `runs.csv` cell).
pub fn name_rule(name: &str) -> Option<String> {
    let allowed = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.');
    if name.is_empty() || name.len() > MAX_NAME {
        Some(format!(
            "must have 1 to {MAX_NAME} characters, got {}",
            name.len()
        ))
    } else if let Some(c) = name.chars().find(|&c| !allowed(c)) {
        Some(format!(
            "{name:?} has {c:?}: use ASCII letters, digits, '-', '_' or '.'"
        ))
    } else if name.starts_with(['-', '.']) {
        Some(format!("{name:?} must not begin with '-' or '.'"))
    } else {
        None
    }
}
