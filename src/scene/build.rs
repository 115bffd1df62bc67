//! From a parsed scene file to a validated [`Scene`]: every field checked where it is read
//! (its located error otherwise), the planes and features built, and the goal's and the
//! start's views checked.

use super::error::FieldPath;
use super::layout::{plane_features, polygon, pose};
use super::spec::{self, SceneSpec};
use super::{name_rule, BatchSpec, Scene, Stop, MAX_DT, MIN_PLANE_FEATURES};
use crate::control::{ControlParams, LawKind};
use crate::geometry::{Brown, Distortion, Fisheye, Intrinsics, Pixel, Pose};
use crate::model::{BelievedCamera, Noise, Plane, PlaneLabel, RobotParams, TrueCamera};
use crate::vision::{EstimatorKind, VisionParams};

/// A field and what is wrong with it.
pub(super) type Invalid = (FieldPath, String);

pub(super) fn root(key: &'static str) -> FieldPath {
    FieldPath::default().key(key)
}

pub(super) fn finite(path: FieldPath, values: &[f64]) -> Result<(), Invalid> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) if values.len() > 1 => Err((
            path.index(i),
            format!("expected a finite number, got {}", values[i]),
        )),
        Some(i) => Err((path, format!("expected a finite number, got {}", values[i]))),
    }
}

/// The filtered estimator's beliefs (`[vision] filter_*`), by default those the scene's noise
/// and arm imply: the pixel noise of `[noise]` (at least [`MIN_FILTER_SIGMA_PX`]: a
/// measurement is never exact), its drift over the image period (`drift_sigma` a control
/// period, a random walk), and an executed twist that differs from the commanded one by half
/// of it with `[robot]` (a lag or a latency), exactly without.
fn filter_belief(
    v: &spec::VisionSpec,
    noise: &Noise,
    robot: Option<&RobotParams>,
) -> Result<crate::vision::filter::FilterBelief, Invalid> {
    let at = root("vision");
    let periods = robot.map_or(1, |r| r.camera_every) as f64;
    let given = |key: &'static str, value: Option<f64>| {
        value.map(|x| non_negative(at.key(key), x)).transpose()
    };
    Ok(crate::vision::filter::FilterBelief {
        pixel_sigma_px: match given("filter_pixel_sigma", v.filter_pixel_sigma)? {
            Some(x) => positive(at.key("filter_pixel_sigma"), x)?,
            None => noise.pixel_sigma.max(MIN_FILTER_SIGMA_PX),
        },
        drift_px: given("filter_drift_sigma", v.filter_drift_sigma)?
            .unwrap_or(noise.drift_sigma * periods.sqrt()),
        twist_error: given("filter_twist_error", v.filter_twist_error)?
            .unwrap_or(if robot.is_some() { 0.5 } else { 0.0 }),
        start_images: v
            .filter_start_images
            .map_or(crate::vision::filter::START_IMAGES, |n| n as usize),
    })
}

/// The least pixel noise the filtered estimator believes by default, pixels.
pub const MIN_FILTER_SIGMA_PX: f64 = 0.05;

pub(super) fn positive(path: FieldPath, value: f64) -> Result<f64, Invalid> {
    finite(path.clone(), &[value])?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err((path, format!("must be positive, got {value}")))
    }
}

/// `value` as a probability, in [0, 1].
fn probability(path: FieldPath, value: f64) -> Result<f64, Invalid> {
    let p = non_negative(path.clone(), value)?;
    if p > 1.0 {
        return Err((path, format!("a probability, at most 1, got {p}")));
    }
    Ok(p)
}

pub(super) fn non_negative(path: FieldPath, value: f64) -> Result<f64, Invalid> {
    finite(path.clone(), &[value])?;
    if value >= 0.0 {
        Ok(value)
    } else {
        Err((path, format!("must be zero or positive, got {value}")))
    }
}

pub(super) fn build(
    spec: SceneSpec,
    default_name: String,
    dir: &std::path::Path,
) -> Result<Scene, Invalid> {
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
        if v > super::MAX_IMAGE_SIDE {
            return Err((
                cam.key(key),
                format!("at most {} pixels, got {v}", super::MAX_IMAGE_SIDE),
            ));
        }
    }
    let pixels = u64::from(c.width) * u64::from(c.height);
    if pixels > super::MAX_IMAGE_PIXELS {
        return Err((
            cam.key("height"),
            format!(
                "{} x {} = {pixels} pixels, more than the {} servo renders (its views \
                 are drawn at the camera's size): use a smaller camera, scaling fx, fy, cx, cy \
                 with it",
                c.width,
                c.height,
                super::MAX_IMAGE_PIXELS
            ),
        ));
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
    let true_lens = lens(c.distortion.as_ref(), cam.key("distortion"), &camera)?;
    let (believed, hand_eye) = calibration(spec.calibration.as_ref(), &camera, true_lens)?;
    let robot = robot(spec.robot.as_ref())?;
    let goal = pose(&spec.goal, root("goal"))?;
    let start = pose(&spec.start, root("start"))?;
    if spec.planes.is_empty() {
        return Err((
            FieldPath::default(),
            "a scene needs at least one [[plane]]".into(),
        ));
    }
    let sensor = super::imaging::sensor(spec.sensor.as_ref())?;
    let detected = sensor.detection();
    if spec.planes.len() > super::MAX_PLANES {
        return Err((
            root("plane").index(super::MAX_PLANES),
            format!(
                "{} planes; a scene has at most {} (a servo scene is a few planar regions: \
                 model a curved surface by a few facets, not by thousands)",
                spec.planes.len(),
                super::MAX_PLANES
            ),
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
        let texture = super::imaging::texture(p.texture.as_ref(), &at, i, &polygon, dir)?;
        let first = features.len();
        match (&p.features, detected) {
            (Some(_), Some(_)) => {
                return Err((
                    at.key("features"),
                    "the features are detected in the goal image ([sensor] features = \
                     \"detected\"): remove this plane's features, or track them with \
                     features = \"scene\""
                        .into(),
                ))
            }
            (None, None) => {
                return Err((
                    at.key("features"),
                    "missing field `features`: a plane lists its feature points (grid, random \
                     or points), unless [sensor] features = \"detected\""
                        .into(),
                ))
            }
            (Some(f), None) => plane_features(f, &p.name, &polygon, i, &at, &mut features)?,
            (None, Some(_)) => {}
        }
        let count = features.len() - first;
        if detected.is_none() && count < MIN_PLANE_FEATURES {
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
            texture,
        });
    }
    if let Some(detection) = detected {
        let camera = TrueCamera::with_lens(camera, true_lens);
        let found =
            crate::world::detect_features(camera, &planes, &goal, &detection, MIN_PLANE_FEATURES)
                .map_err(|e| {
                (
                    root("plane").index(e.plane).key("texture"),
                    format!(
                        "plane {:?} shows {} corner(s) of its texture in the goal image, whose \
                     tracking windows ({} px) lie on it; a homography needs at least \
                     {MIN_PLANE_FEATURES}: give it more texture or contrast, or lower \
                     [sensor] min_spacing_px or window_px",
                        planes[e.plane].name, e.found, detection.window_px
                    ),
                )
            })?;
        for (plane, on) in planes.iter_mut().zip(found) {
            let first = features.len();
            features.extend(on);
            plane.features = first..features.len();
        }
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
        outlier_rate: probability(root("noise").key("outlier_rate"), n.outlier_rate)?,
        outlier_radius_px: positive(root("noise").key("outlier_radius_px"), n.outlier_radius_px)?,
        stuck_rate: probability(root("noise").key("stuck_rate"), n.stuck_rate)?,
        swap_rate: probability(root("noise").key("swap_rate"), n.swap_rate)?,
    };
    if sensor.on_images() {
        // An image tracker's errors come from its images, not from these.
        let synthetic = [
            ("pixel_sigma", noise.pixel_sigma > 0.0),
            ("drift_sigma", noise.drift_sigma > 0.0),
            ("drift_time_constant_s", tau > 0.0),
            ("goal_noise", noise.goal_noise),
            ("outlier_rate", noise.outlier_rate > 0.0),
            ("stuck_rate", noise.stuck_rate > 0.0),
            ("swap_rate", noise.swap_rate > 0.0),
        ];
        if let Some((key, _)) = synthetic.iter().find(|(_, set)| *set) {
            return Err((
                root("noise").key(key),
                format!(
                    "[noise] {key} is the synthetic tracker's; an image sensor's errors come \
                     from its images (their noise: [sensor] read_noise, full_well): remove it, or \
                     use [sensor] kind = \"points\""
                ),
            ));
        }
    }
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
        latency_compensation_steps: if k.latency_compensation_steps > MAX_LATENCY_STEPS {
            return Err((
                ctl.key("latency_compensation_steps"),
                format!(
                    "at most {MAX_LATENCY_STEPS} control periods, got {}",
                    k.latency_compensation_steps
                ),
            ));
        } else {
            k.latency_compensation_steps as usize
        },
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
        desired_depth: match positive(ctl.key("desired_depth"), k.desired_depth)? {
            d if d > super::MAX_DISTANCE_M => {
                return Err((
                    ctl.key("desired_depth"),
                    format!("at most {} m, got {d:?}", super::MAX_DISTANCE_M),
                ))
            }
            d => d,
        },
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
            spec::Estimator::Filtered => EstimatorKind::Filtered,
        },
        goal_normal: spec.vision.goal_normal,
        filter: filter_belief(&spec.vision, &noise, robot.as_ref())?,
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
        if *v > super::MAX_DISTANCE_M {
            return Err((
                at.key("position_box").index(i),
                format!("at most {} m, got {v:?}", super::MAX_DISTANCE_M),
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
    let set: Vec<&str> = spec.calibration.as_ref().map_or(Vec::new(), |c| {
        [("fx", c.fx), ("fy", c.fy), ("cx", c.cx), ("cy", c.cy)]
            .into_iter()
            .filter_map(|(k, v)| v.map(|_| k))
            .collect()
    });
    let batch = BatchSpec {
        position_box: b.position_box,
        max_rotation_deg,
        around_start: b.around == spec::Around::Start,
        all_planes_visible: b.all_planes_visible,
        vary: super::vary::parse(&b.vary, &at.key("vary"), &set, true_lens.is_some())?,
    };
    let goal_from_world = goal.inverse();
    let scene = Scene {
        name,
        camera: TrueCamera::with_lens(camera, true_lens),
        believed,
        hand_eye,
        robot,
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
        sensor,
        dir: dir.to_path_buf(),
        source: String::new(),
    };
    check_views(&scene)?;
    Ok(scene)
}

/// The believed camera of `[calibration]` (the true `camera` when absent) and the camera's
/// mounting on the commanded frame (`tool_from_camera`), `None` when the two coincide.
fn calibration(
    spec: Option<&spec::CalibrationSpec>,
    camera: &Intrinsics,
    true_lens: Option<Distortion>,
) -> Result<(BelievedCamera, Option<Pose>), Invalid> {
    let Some(c) = spec else {
        return Ok((BelievedCamera::with_lens(*camera, true_lens), None));
    };
    let at = root("calibration");
    // A believed value, or the true one changed by its error; not both.
    let believed = |name: &'static str,
                    error: &'static str,
                    value: Option<f64>,
                    err: Option<f64>,
                    truth: f64,
                    relative: bool|
     -> Result<f64, Invalid> {
        match (value, err) {
            (Some(_), Some(_)) => Err((
                at.key(error),
                format!("give either {name} or {error}, not both"),
            )),
            (Some(v), None) => {
                finite(at.key(name), &[v])?;
                Ok(v)
            }
            (None, Some(e)) => {
                finite(at.key(error), &[e])?;
                Ok(if relative {
                    truth * (1.0 + e)
                } else {
                    truth + e
                })
            }
            (None, None) => Ok(truth),
        }
    };
    let fx = believed("fx", "fx_error", c.fx, c.fx_error, camera.fx, true)?;
    let fy = believed("fy", "fy_error", c.fy, c.fy_error, camera.fy, true)?;
    for (key, v) in [("fx", fx), ("fy", fy)] {
        if v <= 0.0 {
            return Err((
                at.key(key),
                format!("the believed {key} must be positive, got {v}"),
            ));
        }
    }
    let k = Intrinsics {
        fx,
        fy,
        cx: believed("cx", "cx_error", c.cx, c.cx_error, camera.cx, false)?,
        cy: believed("cy", "cy_error", c.cy, c.cy_error, camera.cy, false)?,
        ..*camera
    };
    let hand_eye = match &c.hand_eye {
        None => None,
        Some(h) => {
            let he = at.key("hand_eye");
            finite(he.key("translation"), &h.translation)?;
            finite(he.key("theta_u_deg"), &h.theta_u_deg)?;
            let w = nalgebra::Vector3::from(h.theta_u_deg) * std::f64::consts::PI / 180.0;
            Some(Pose::from_parts(
                nalgebra::Translation3::from(nalgebra::Vector3::from(h.translation)),
                nalgebra::UnitQuaternion::from_scaled_axis(w),
            ))
        }
    };
    let believed_lens = match &c.distortion {
        None => true_lens,
        Some(d) => lens(Some(d), at.key("distortion"), &k)?,
    };
    Ok((BelievedCamera::with_lens(k, believed_lens), hand_eye))
}

/// A `distortion` table, validated: the model's own coefficients only, finite, and a lens
/// that is invertible over the whole image of `camera` (`None`: absent or `model = "none"`).
fn lens(
    spec: Option<&spec::DistortionSpec>,
    at: FieldPath,
    camera: &Intrinsics,
) -> Result<Option<Distortion>, Invalid> {
    let Some(d) = spec else {
        return Ok(None);
    };
    let given = [
        ("k1", d.k1),
        ("k2", d.k2),
        ("k3", d.k3),
        ("k4", d.k4),
        ("p1", d.p1),
        ("p2", d.p2),
    ];
    let takes: &[&str] = match d.model.as_str() {
        "brown" => &["k1", "k2", "k3", "p1", "p2"],
        "fisheye" => &["k1", "k2", "k3", "k4"],
        "none" => &[],
        other => {
            return Err((
                at.key("model"),
                format!("expected \"brown\", \"fisheye\" or \"none\", got {other:?}"),
            ))
        }
    };
    for (key, value) in given {
        if let Some(v) = value {
            if !takes.contains(&key) {
                return Err((
                    at.key(key),
                    format!(
                        "model {:?} has no coefficient {key} (it takes {})",
                        d.model,
                        if takes.is_empty() {
                            "none".to_string()
                        } else {
                            takes.join(", ")
                        }
                    ),
                ));
            }
            finite(at.key(key), &[v])?;
        }
    }
    let c = |v: Option<f64>| v.unwrap_or(0.0);
    let lens = match d.model.as_str() {
        "brown" => Distortion::Brown(Brown {
            k1: c(d.k1),
            k2: c(d.k2),
            k3: c(d.k3),
            p1: c(d.p1),
            p2: c(d.p2),
        }),
        "fisheye" => Distortion::Fisheye(Fisheye {
            k1: c(d.k1),
            k2: c(d.k2),
            k3: c(d.k3),
            k4: c(d.k4),
        }),
        _ => return Ok(None),
    };
    invertible_over_image(&lens, camera).map_err(|why| (at, why))?;
    Ok(Some(lens))
}

/// Largest round-trip error of the inversion accepted at validation, pixels.
const ROUND_TRIP_PX: f64 = 1e-6;

/// Whether every pixel of `camera`'s image has one pinhole point under `lens`: the image's
/// farthest corner inside the radius where the lens folds over, and the inversion converging
/// and round-tripping on a 33 x 33 grid of the image (its border included).
fn invertible_over_image(lens: &Distortion, camera: &Intrinsics) -> Result<(), String> {
    let (w, h) = (camera.width as f64, camera.height as f64);
    let corner = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .into_iter()
        .map(|(u, v)| camera.to_normalized(&Pixel::new(u, v)))
        .map(|x| x.x.hypot(x.y))
        .fold(0.0, f64::max);
    if let Some((_, folds_at)) = lens.fold() {
        if folds_at <= corner {
            return Err(format!(
                "this {} lens folds over inside the image: its distorted radius stops growing \
                 at {folds_at:.4} (normalised), and the image's corners reach {corner:.4}; no \
                 pinhole point is imaged there. Check the coefficients' signs and scale \
                 (OpenCV's convention, normalised coordinates), or use a smaller image",
                lens.name()
            ));
        }
    }
    const GRID: usize = 32;
    for i in 0..=GRID {
        for j in 0..=GRID {
            let px = Pixel::new(w * i as f64 / GRID as f64, h * j as f64 / GRID as f64);
            let distorted = camera.to_normalized(&px);
            let back = lens
                .undistort(&distorted, &distorted)
                .map(|x| camera.to_pixel(&lens.distort(&x)));
            if !back.is_some_and(|b| (b - px).norm() <= ROUND_TRIP_PX) {
                return Err(format!(
                    "this {} lens cannot be inverted at pixel ({:.1}, {:.1}) of the image (the \
                     tangential terms fold it over there); check the coefficients (OpenCV's \
                     convention, normalised coordinates)",
                    lens.name(),
                    px.x,
                    px.y
                ));
            }
        }
    }
    Ok(())
}

/// Most control periods of latency: a bound on the commands held in flight.
pub const MAX_LATENCY_STEPS: u32 = 1000;

/// `[robot]`, validated (`None` when absent).
fn robot(spec: Option<&spec::RobotSpec>) -> Result<Option<RobotParams>, Invalid> {
    let Some(r) = spec else {
        return Ok(None);
    };
    let at = root("robot");
    if r.latency_steps > MAX_LATENCY_STEPS {
        return Err((
            at.key("latency_steps"),
            format!(
                "at most {MAX_LATENCY_STEPS} control periods, got {}",
                r.latency_steps
            ),
        ));
    }
    let limit = |key: &'static str, v: Option<f64>| -> Result<f64, Invalid> {
        v.map_or(Ok(f64::INFINITY), |v| positive(at.key(key), v))
    };
    let camera_every = r.camera_every.unwrap_or(1);
    if !(1..=MAX_LATENCY_STEPS).contains(&camera_every) {
        return Err((
            at.key("camera_every"),
            format!("a whole number of control periods from 1 to {MAX_LATENCY_STEPS}, got {camera_every}"),
        ));
    }
    Ok(Some(RobotParams {
        latency_steps: r.latency_steps as usize,
        camera_every: camera_every as usize,
        time_constant_s: non_negative(at.key("time_constant_s"), r.time_constant_s)?,
        linear_speed_limit: limit("linear_speed_limit", r.linear_speed_limit)?,
        angular_speed_limit: limit("angular_speed_limit", r.angular_speed_limit)?,
        linear_accel_limit: limit("linear_accel_limit", r.linear_accel_limit)?,
        angular_accel_limit: limit("angular_accel_limit", r.angular_accel_limit)?,
    }))
}

/// The goal camera must see at least 4 features of every plane (it defines the goal image) and
/// the start camera at least 4 features of some plane.
fn check_views(scene: &Scene) -> Result<(), Invalid> {
    let world = scene.world();
    let from_goal = world.seen_per_plane(&scene.world_from_goal);
    for (i, (plane, &seen)) in scene.planes.iter().zip(&from_goal).enumerate() {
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
    let best = world
        .seen_per_plane(&scene.world_from_start)
        .into_iter()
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
