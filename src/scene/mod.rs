//! Scenes: loading and validating a TOML scene file into a [`Scene`].
//!
//! Every rule a scene must satisfy is checked here, and every failure is a [`SceneError`]
//! that names the file, line, column and field.

mod error;
mod spec;

pub use crate::model::{Feature, Noise, Plane};
pub use error::{FieldPath, SceneError, Seg};
pub use spec::SceneSpec;

use crate::control::{ControlParams, LawKind};
use crate::geometry::{exp_se3, Intrinsics, Polygon, Pose, Twist};
use crate::model::{BelievedCamera, PlaneLabel, Taught, TrueCamera};
use crate::vision::{EstimatorKind, VisionParams};
use crate::world::{Sensor, SyntheticTracker, World};
use nalgebra::{Matrix3, Point2, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use spec::{FeatureSpec, PlaneSpec, PoseSpec};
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
}

impl Default for BatchSpec {
    fn default() -> Self {
        Self {
            position_box: [0.2, 0.15, 0.2],
            max_rotation_deg: 30.0,
            around_start: false,
            all_planes_visible: false,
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
    /// The camera the laws believe in.
    pub(crate) believed: BelievedCamera,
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

    /// The camera the laws and estimators believe in: today the true one.
    pub fn believed_camera(&self) -> &BelievedCamera {
        &self.believed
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
        let mut scene = Scene::parse_named(&path, &text, self.name.clone())?;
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

    /// The sensor this scene's runs measure with: the synthetic tracker of `[noise]`, seeded
    /// by `[noise] seed` (a new sensor is one implementation of [`Sensor`] and its arm here).
    pub fn sensor(&self) -> Box<dyn Sensor> {
        Box::new(SyntheticTracker::new(self.noise, self.features.len()))
    }

    /// What this scene's laws are built from ([`crate::control::make_controller`]).
    pub fn setup(&self) -> crate::control::Setup<'_> {
        crate::control::Setup {
            camera: self.believed,
            planes: &self.labels,
            control: &self.control,
            vision: self.vision,
            taught: self.taught(),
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
        Self::parse_named(path, text, default_name)
    }

    /// [`Scene::parse`] with `default_name` for a text without `name`.
    fn parse_named(path: &Path, text: &str, default_name: String) -> Result<Self, SceneError> {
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
        let mut scene =
            build(spec, default_name).map_err(|(field, message)| fail(field, message))?;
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

type Invalid = (FieldPath, String);

fn root(key: &'static str) -> FieldPath {
    FieldPath::default().key(key)
}

fn finite(path: FieldPath, values: &[f64]) -> Result<(), Invalid> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) if values.len() > 1 => Err((
            path.index(i),
            format!("expected a finite number, got {}", values[i]),
        )),
        Some(i) => Err((path, format!("expected a finite number, got {}", values[i]))),
    }
}

fn positive(path: FieldPath, value: f64) -> Result<f64, Invalid> {
    finite(path.clone(), &[value])?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err((path, format!("must be positive, got {value}")))
    }
}

fn non_negative(path: FieldPath, value: f64) -> Result<f64, Invalid> {
    finite(path.clone(), &[value])?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err((path, format!("must be zero or positive, got {value}")))
    }
}

/// Most features a plane may ask for (`grid` nx x ny, `random`, `points`).
pub const MAX_PLANE_FEATURES: usize = 10_000;

/// Most features a scene may have.
pub const MAX_FEATURES: usize = 100_000;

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

fn build(spec: SceneSpec, default_name: String) -> Result<Scene, Invalid> {
    let named = spec.name.is_some();
    let name = spec.name.unwrap_or(default_name);
    if let Some(why) = name_rule(&name) {
        let hint = if named {
            String::new()
        } else {
            " (the file's name; set `name = ...` in the scene)".to_string()
        };
        return Err((root("name"), format!("{why}{hint}")));
    }
    let c = &spec.camera;
    let cam = root("camera");
    for (key, v) in [("width", c.width), ("height", c.height)] {
        if v == 0 {
            return Err((cam.key(key), "must be a positive number of pixels".into()));
        }
    }
    let camera = Intrinsics {
        width: c.width,
        height: c.height,
        fx: positive(cam.key("fx"), c.fx)?,
        fy: positive(cam.key("fy"), c.fy)?,
        cx: {
            finite(cam.key("cx"), &[c.cx])?;
            c.cx
        },
        cy: {
            finite(cam.key("cy"), &[c.cy])?;
            c.cy
        },
    };
    let goal = pose(&spec.goal, root("goal"))?;
    let start = pose(&spec.start, root("start"))?;
    if spec.planes.is_empty() {
        return Err((
            FieldPath::default(),
            "a scene needs at least one [[plane]]".into(),
        ));
    }
    let mut planes = Vec::with_capacity(spec.planes.len());
    let mut features = Vec::new();
    for (i, p) in spec.planes.iter().enumerate() {
        let at = root("plane").index(i);
        if let Some(why) = name_rule(&p.name) {
            return Err((at.key("name"), why));
        }
        if let Some(j) = spec.planes[..i].iter().position(|q| q.name == p.name) {
            return Err((
                at.key("name"),
                format!("plane name {:?} is already used by plane[{j}]", p.name),
            ));
        }
        let polygon = polygon(p, &at, &goal)?;
        let first = features.len();
        plane_features(p, &polygon, i, &at, &mut features)?;
        let count = features.len() - first;
        if count < MIN_PLANE_FEATURES {
            return Err((
                at.key("features"),
                format!("plane {:?} has {count} feature(s); a homography needs at least {MIN_PLANE_FEATURES}", p.name),
            ));
        }
        planes.push(Plane {
            name: p.name.clone(),
            polygon,
            two_sided: p.two_sided,
            features: first..features.len(),
        });
    }
    let n = &spec.noise;
    let tau = non_negative(
        root("noise").key("drift_time_constant_s"),
        n.drift_time_constant_s,
    )?;
    let noise = Noise {
        pixel_sigma: non_negative(root("noise").key("pixel_sigma"), n.pixel_sigma)?,
        drift_sigma: non_negative(root("noise").key("drift_sigma"), n.drift_sigma)?,
        // The control period is validated below; a non-positive one is refused there.
        drift_decay: if tau > 0.0 {
            (-spec.control.dt.max(0.0) / tau).exp()
        } else {
            1.0
        },
        seed: n.seed,
        goal_noise: n.goal_noise,
    };
    let k = &spec.control;
    let ctl = root("control");
    let law = k
        .law
        .parse::<LawKind>()
        .map_err(|e| (ctl.key("law"), e.to_string()))?;
    if k.max_steps == 0 {
        return Err((ctl.key("max_steps"), "must be at least 1".into()));
    }
    let gain = positive(ctl.key("gain"), k.gain)?;
    let optional_gain =
        |key: &'static str, v: Option<f64>| v.map_or(Ok(gain), |v| positive(ctl.key(key), v));
    if let Some(r) = k.reference_feature {
        if r >= features.len() {
            return Err((
                ctl.key("reference_feature"),
                format!(
                    "feature {r} does not exist: the scene has {} (indices from 0)",
                    features.len()
                ),
            ));
        }
    }
    let control = ControlParams {
        law,
        gain,
        gain_v: optional_gain("gain_v", k.gain_v)?,
        gain_xy: optional_gain("gain_xy", k.gain_xy)?,
        gain_z: optional_gain("gain_z", k.gain_z)?,
        reference_feature: k.reference_feature,
        plane: match &k.plane {
            None => None,
            Some(name) => Some(planes.iter().position(|p| &p.name == name).ok_or_else(|| {
                let names: Vec<&str> = planes.iter().map(|p| p.name.as_str()).collect();
                (
                    ctl.key("plane"),
                    format!(
                        "no plane is named {name:?}; the planes are: {}",
                        names.join(", ")
                    ),
                )
            })?),
        },
        fused_homography: k.homography == spec::HomographySpec::Fused,
        fixed_scale: k.scale == spec::ScaleSpec::Fixed,
        ibvs_depth: k.ibvs_depth,
        translation_gate: k.translation_gate,
        switch_det: non_negative(ctl.key("switch_det"), k.switch_det)?,
        triplet: match k.triplet {
            None => None,
            Some(t) => {
                if let Some(&bad) = t.iter().find(|&&i| i >= features.len()) {
                    return Err((
                        ctl.key("triplet"),
                        format!(
                            "feature {bad} does not exist: the scene has {} (indices from 0)",
                            features.len()
                        ),
                    ));
                }
                if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                    return Err((
                        ctl.key("triplet"),
                        "the triplet needs three different features".into(),
                    ));
                }
                Some(t)
            }
        },
        dt: {
            let dt = positive(ctl.key("dt"), k.dt)?;
            if dt > MAX_DT {
                return Err((
                    ctl.key("dt"),
                    format!("a control period of at most {MAX_DT} s, got {dt:e} s"),
                ));
            }
            dt
        },
        max_steps: k.max_steps,
        desired_depth: positive(ctl.key("desired_depth"), k.desired_depth)?,
        max_linear_speed: match k.max_linear_speed {
            Some(v) => positive(ctl.key("max_linear_speed"), v)?,
            None => spec::DEFAULT_LINEAR_SPEED * k.desired_depth,
        },
        max_angular_speed: positive(ctl.key("max_angular_speed"), k.max_angular_speed)?,
    };
    if k.max_speed.is_some() {
        return Err((
            ctl.key("max_speed"),
            "max_speed is now two limits: max_linear_speed (m/s, default 5 x desired_depth) \
             and max_angular_speed (rad/s, default pi); write those instead"
                .into(),
        ));
    }
    let stop = Stop {
        // 0: never met (a run to `max_steps`, as benchmarks want).
        translation: non_negative(root("stop").key("translation"), spec.stop.translation)?,
        rotation_deg: non_negative(root("stop").key("rotation_deg"), spec.stop.rotation_deg)?,
    };
    let w = &spec.weights;
    let at = root("weights");
    if w.max_bases == 0 {
        return Err((at.key("max_bases"), "must be at least 1".into()));
    }
    finite(at.key("area_rate_thres"), &[w.area_rate_thres])?;
    let vision = VisionParams {
        reproj_thres_px: non_negative(at.key("reproj_thres_px"), w.reproj_thres_px)?,
        reproj_sigma_px: positive(at.key("reproj_sigma_px"), w.reproj_sigma_px)?,
        det_thres: non_negative(at.key("det_thres"), w.det_thres)?,
        det_sigma: positive(at.key("det_sigma"), w.det_sigma)?,
        area_rate_thres: w.area_rate_thres,
        area_rate_sigma: positive(at.key("area_rate_sigma"), w.area_rate_sigma)?,
        area_smoothing_s: non_negative(at.key("area_smoothing_s"), w.area_smoothing_s)?,
        border_margin_px: non_negative(at.key("border_margin_px"), w.border_margin_px)?,
        smoothing_s: non_negative(at.key("smoothing_s"), w.smoothing_s)?,
        max_bases: w.max_bases as usize,
        robust: spec.vision.robust,
        estimator: match spec.vision.estimator {
            spec::Estimator::Joint => EstimatorKind::Joint,
            spec::Estimator::Fused => EstimatorKind::Fused,
        },
        goal_normal: spec.vision.goal_normal,
    };
    let b = &spec.batch;
    let at = root("batch");
    for (i, v) in b.position_box.iter().enumerate() {
        if !v.is_finite() || *v < 0.0 {
            return Err((
                at.key("position_box").index(i),
                format!("must be zero or positive, got {v}"),
            ));
        }
    }
    let max_rotation_deg = non_negative(at.key("max_rotation_deg"), b.max_rotation_deg)?;
    if max_rotation_deg > 180.0 {
        return Err((
            at.key("max_rotation_deg"),
            format!("at most 180 degrees, got {max_rotation_deg}"),
        ));
    }
    let batch = BatchSpec {
        position_box: b.position_box,
        max_rotation_deg,
        around_start: b.around == spec::Around::Start,
        all_planes_visible: b.all_planes_visible,
    };
    let goal_from_world = goal.inverse();
    let scene = Scene {
        name,
        camera: TrueCamera::new(camera),
        believed: BelievedCamera::new(camera),
        world_from_goal: goal,
        world_from_start: start,
        labels: planes
            .iter()
            .map(|p| PlaneLabel {
                name: p.name.clone(),
                features: p.features.clone(),
            })
            .collect(),
        goal_normals: planes.iter().map(|p| p.in_camera(&goal).0).collect(),
        goal_depths: features
            .iter()
            .map(|f| (goal_from_world * nalgebra::Point3::from(f.position)).z)
            .collect(),
        planes,
        features,
        noise,
        control,
        stop,
        vision,
        batch,
        source: String::new(),
    };
    check_views(&scene)?;
    Ok(scene)
}

/// A camera pose from a position and either theta-u (degrees) or a look-at target.
fn pose(spec: &PoseSpec, at: FieldPath) -> Result<Pose, Invalid> {
    finite(at.key("position"), &spec.position)?;
    let position = Vector3::from(spec.position);
    let rotation = match (spec.theta_u_deg, spec.look_at) {
        (Some(_), Some(_)) => {
            return Err((
                at.key("look_at"),
                "give either theta_u_deg or look_at, not both".into(),
            ))
        }
        (Some(tu), None) => {
            finite(at.key("theta_u_deg"), &tu)?;
            if spec.up.is_some() {
                return Err((
                    at.key("up"),
                    "up goes with look_at, not with theta_u_deg".into(),
                ));
            }
            let w = Vector3::from(tu) * std::f64::consts::PI / 180.0;
            exp_se3(&Twist::rotation(w)).rotation
        }
        (None, Some(target)) => {
            finite(at.key("look_at"), &target)?;
            let up = spec.up.unwrap_or([0.0, -1.0, 0.0]);
            finite(at.key("up"), &up)?;
            look_at(&position, &Vector3::from(target), &Vector3::from(up))
                .map_err(|m| (at.key("look_at"), m))?
        }
        (None, None) if spec.up.is_some() => {
            return Err((
                at.key("up"),
                "up goes with look_at (give look_at, or remove up)".into(),
            ))
        }
        (None, None) => UnitQuaternion::identity(),
    };
    Ok(Pose::from_parts(position.into(), rotation))
}

/// The orientation whose optical axis (z) points from `eye` to `target`, with `up` appearing
/// upwards in the image (camera y points down, so `y` is `-up` made orthogonal to z).
fn look_at(
    eye: &Vector3<f64>,
    target: &Vector3<f64>,
    up: &Vector3<f64>,
) -> Result<UnitQuaternion<f64>, String> {
    let z = target - eye;
    if z.norm() < 1e-9 {
        return Err("look_at must differ from position".into());
    }
    let z = z.normalize();
    let down = -(up - z * z.dot(up));
    if down.norm() < 1e-9 * up.norm().max(1e-300) || up.norm() == 0.0 {
        return Err("up is parallel to the viewing direction (or zero): give another up".into());
    }
    let y = down.normalize();
    let x = y.cross(&z);
    let r = Matrix3::from_columns(&[x, y, z]);
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(r),
    ))
}

/// The plane's polygon, its normal turned towards the goal camera centre.
fn polygon(p: &PlaneSpec, at: &FieldPath, goal: &Pose) -> Result<Polygon, Invalid> {
    for (j, v) in p.vertices.iter().enumerate() {
        finite(at.key("vertices").index(j), v)?;
    }
    let vertices = p.vertices.iter().map(|v| Vector3::from(*v)).collect();
    let mut polygon = Polygon::new(vertices).map_err(|e| (at.key("vertices"), e.to_string()))?;
    let side = polygon.signed_distance(&goal.translation.vector);
    if side.abs() < 1e-6 {
        return Err((
            at.key("vertices"),
            format!(
                "the goal camera lies in the plane of {:?}: it must see the plane's front",
                p.name
            ),
        ));
    }
    if side < 0.0 {
        polygon.flip();
    }
    Ok(polygon)
}

fn plane_features(
    p: &PlaneSpec,
    polygon: &Polygon,
    plane: usize,
    at: &FieldPath,
    out: &mut Vec<Feature>,
) -> Result<(), Invalid> {
    let at = at.key("features");
    // Sizes are checked before anything is allocated: a grid of 100000 x 100000 is a typo,
    // not 1e10 features.
    let (asked, key) = match &p.features {
        FeatureSpec::Grid([nx, ny]) => (*nx as u64 * *ny as u64, "grid"),
        FeatureSpec::Random(count) => (*count as u64, "random"),
        FeatureSpec::Points(points) => (points.len() as u64, "points"),
    };
    if asked > MAX_PLANE_FEATURES as u64 {
        return Err((
            at.key(key),
            format!(
                "{asked} features on one plane; at most {MAX_PLANE_FEATURES} (a servo loop \
                 tracks tens to hundreds a plane)"
            ),
        ));
    }
    if out.len() as u64 + asked > MAX_FEATURES as u64 {
        return Err((
            at.key(key),
            format!(
                "{} features in the scene with this plane's; at most {MAX_FEATURES}",
                out.len() as u64 + asked
            ),
        ));
    }
    let flat = polygon.flat_vertices();
    let (lo, hi) = flat.iter().fold(
        (
            Point2::new(f64::MAX, f64::MAX),
            Point2::new(f64::MIN, f64::MIN),
        ),
        |(lo, hi), q| {
            (
                Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
            )
        },
    );
    let mut push = |q: Point2<f64>| {
        out.push(Feature {
            position: polygon.from_flat(&q),
            plane,
        })
    };
    match &p.features {
        FeatureSpec::Grid([nx, ny]) => {
            if *nx == 0 || *ny == 0 {
                return Err((
                    at.key("grid"),
                    "grid needs at least one point along each side".into(),
                ));
            }
            // Cell centres of an nx x ny grid over the bounding rectangle, inside the polygon.
            for j in 0..*ny {
                for i in 0..*nx {
                    let q = Point2::new(
                        lo.x + (hi.x - lo.x) * (i as f64 + 0.5) / *nx as f64,
                        lo.y + (hi.y - lo.y) * (j as f64 + 0.5) / *ny as f64,
                    );
                    if polygon.contains_flat(&q, 0.0) {
                        push(q);
                    }
                }
            }
        }
        FeatureSpec::Random(count) => {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed_f00d ^ plane as u64);
            let mut placed = 0;
            let mut tries = 0u64;
            while placed < *count {
                tries += 1;
                if tries > 1000 * (*count as u64 + 1) {
                    return Err((
                        at.key("random"),
                        "could not place random points inside the polygon".into(),
                    ));
                }
                let q = Point2::new(rng.gen_range(lo.x..=hi.x), rng.gen_range(lo.y..=hi.y));
                if polygon.contains_flat(&q, 0.0) {
                    push(q);
                    placed += 1;
                }
            }
        }
        FeatureSpec::Points(points) => {
            let extent = (hi - lo).norm().max(1.0);
            for (j, pt) in points.iter().enumerate() {
                let at = at.key("points").index(j);
                finite(at.clone(), pt)?;
                let v = Vector3::from(*pt);
                let off = polygon.signed_distance(&v).abs();
                if off > 1e-6 * extent {
                    return Err((
                        at,
                        format!("the point lies {off:.3e} m off the plane of {:?}", p.name),
                    ));
                }
                let q = polygon.to_flat(&v);
                if !polygon.contains_flat(&q, -1e-9 * extent) {
                    return Err((
                        at,
                        format!("the point is outside the polygon of {:?}", p.name),
                    ));
                }
                push(q);
            }
        }
    }
    Ok(())
}

/// The goal camera must see at least 4 features of every plane (it defines the goal image) and
/// the start camera at least 4 features of some plane.
fn check_views(scene: &Scene) -> Result<(), Invalid> {
    let world = scene.world();
    for (i, plane) in scene.planes.iter().enumerate() {
        let seen = world.seen_features(&scene.world_from_goal, i);
        if seen < MIN_PLANE_FEATURES {
            return Err((
                root("plane").index(i),
                format!(
                    "the goal camera sees {seen} of the {} features of plane {:?}; every plane needs at \
                     least {MIN_PLANE_FEATURES} in the goal image (move the goal or the plane)",
                    plane.features.len(),
                    plane.name
                ),
            ));
        }
    }
    let best = (0..scene.planes.len())
        .map(|i| world.seen_features(&scene.world_from_start, i))
        .max()
        .unwrap_or(0);
    if best < MIN_PLANE_FEATURES {
        return Err((
            root("start"),
            format!(
                "the start camera sees no plane (at most {best} features of one plane are in view, \
                 {MIN_PLANE_FEATURES} needed): turn it towards the scene"
            ),
        ));
    }
    Ok(())
}
