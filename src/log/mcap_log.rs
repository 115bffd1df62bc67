//! `run.mcap`: the run for Foxglove, on its well-known schemas (3D, Image, Plot panels) plus
//! three small numeric messages for plotting. Topics (docs/output.md):
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/tf` | `foxglove.FrameTransforms` (world -> camera, world -> goal_camera) | every step |
//! | `/camera/calibration` | `foxglove.CameraCalibration` (frame `camera`) | every step |
//! | `/camera/annotations` | `foxglove.ImageAnnotations` (measured dots, true crosses) | every step |
//! | `/camera/goal` | `foxglove.ImageAnnotations` (goal squares, the image frame) | first step, then every 50 |
//! | `/camera/trails` | `foxglove.ImageAnnotations` (short trails of the measured points) | every 5 steps |
//! | `/twist` | `servotwist.ServoTwist` | every step |
//! | `/errors` | `servoerrors.ServoErrors` | every step |
//! | `/weights` | `servoweights.ServoWeights` | every step |
//! | `/scene` | `foxglove.SceneUpdate` (planes, features, both frusta; at the end the reconstructed planes) | first step, then every 50, and the last |
//! | `/camera_path` | `foxglove.SceneUpdate` (the camera path so far, at most 1024 points) | every 5 steps and the last |
//! | `/events` | `foxglove.Log` (how the run ended, switches) | when they happen |
//! | `/camera/image` | `foxglove.CompressedImage` (PNG: the planes as the camera sees them) | every `image_every` steps and the last |
//! | `/filter/pose` | `servoposebelief.ServoPoseBelief` (the filtered estimator's pose and covariance) | every step with a filtered pose, only with `[vision] estimator = "filtered"` |
//!
//! "Every step" means every logged step ([`LogOptions::log_every`]); the cadences of `/scene`,
//! `/camera/goal`, `/camera/trails` and `/camera_path` count logged steps.

use super::mcap_scene::{
    calibration, color, encoded_scene, fx_pose, path_update, point3, reconstruction_entities,
    stamp, transform,
};
use super::run_writer::{RunEnd, RunWriter};
use super::{protobuf, Compression, LogOptions};
use crate::geometry::Pixel;
use crate::geometry::Pose;
use crate::scene::Scene;
use crate::sim::StepRecord;
use crate::world::Renderer;
use crate::world::{Frame, SensorImage};
use foxglove::schemas::{
    log, points_annotation, CameraCalibration, Color, CompressedImage, FrameTransforms,
    ImageAnnotations, Log, Point2, Point3, PointsAnnotation, SceneUpdate,
};
use foxglove::{
    Context, Encode, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel,
};
use std::fs::File;
use std::io::{self, BufWriter};
use std::marker::PhantomData;
use std::path::Path;
use std::sync::Arc;

/// Twist applied at a step, camera frame.
#[derive(Debug, Clone, foxglove::Encode)]
pub struct ServoTwist {
    pub vx: f64,
    pub vy: f64,
    pub vz: f64,
    pub wx: f64,
    pub wy: f64,
    pub wz: f64,
}

/// Errors to the goal at a step.
#[derive(Debug, Clone, foxglove::Encode)]
pub struct ServoErrors {
    pub translation_m: f64,
    pub rotation_deg: f64,
    pub image_px: f64,
    pub visible: u32,
}

/// One plane's weight components (as in `weights.csv`).
#[derive(Debug, Clone, foxglove::Encode)]
pub struct PlaneWeight {
    pub plane: String,
    pub lambda: f64,
    pub w_reproj: f64,
    pub w_det: f64,
    pub w_area: f64,
    pub reproj_err: f64,
    pub det: f64,
    pub area_rate: f64,
    pub points: u32,
    pub selected: bool,
}

/// Per-plane weights at a step: the schema of `/weights`, whose messages are encoded from the
/// step's rows by [`protobuf::encode_weights`] (the same bytes as this type's encoder).
#[derive(Debug, Clone, foxglove::Encode)]
pub struct ServoWeights {
    pub planes: Vec<PlaneWeight>,
}

/// The filtered estimator's pose of the camera in the goal frame, `c*Tc`, in metres (the
/// translation divided by the filter's run scale), and its covariance: right perturbation
/// `T = T_hat Exp(delta)`, `delta = (rho, phi)` in the current camera frame (metres, radians),
/// row-major 6 x 6. Then the pose against the truth, which only the log knows: the errors of
/// its translation (mm) and rotation (deg) and the sizes its covariance expects of them, `sqrt`
/// of the trace of its translation and rotation blocks (the root mean square of an error of
/// that covariance), and its normalised estimation error squared `e^T P^-1 e`, `e = Log(T_hat^-1
/// T)` (chi-square of 6 degrees of freedom when the covariance is honest).
#[derive(Debug, Clone, foxglove::Encode)]
pub struct ServoPoseBelief {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub qw: f64,
    pub qx: f64,
    pub qy: f64,
    pub qz: f64,
    pub covariance: Vec<f64>,
    pub error_translation_mm: f64,
    pub expected_translation_mm: f64,
    pub error_rotation_deg: f64,
    pub expected_rotation_deg: f64,
    pub nees: f64,
}

/// A picture of `/camera/image` is rendered again once a polygon corner has moved by this many
/// pixels since the last one (near the goal the camera hardly moves: most pictures are resent).
const SAME_VIEW_PX: f64 = 0.5;

const SCENE_EVERY: u32 = 50;
const PATH_EVERY: u32 = 5;
/// The stored path is halved (every other point kept) when it reaches this many points.
pub(super) const PATH_CAP: usize = 1024;
const TRAIL_LEN: usize = 8;
const TRAIL_EVERY: u32 = 5;

/// A channel whose messages are encoded into the log's one reusable buffer and handed to the
/// writer as bytes: a typed `Channel` encodes into a fresh small-vector buffer byte by byte,
/// which costs more than the rest of the MCAP log (docs/performance.md, "The log thread").
struct Topic<T> {
    raw: Arc<RawChannel>,
    _message: PhantomData<fn(&T)>,
}

impl<T: Encode> Topic<T> {
    fn new(context: &Arc<Context>, topic: &str) -> Self {
        Self {
            raw: context.channel_builder(topic).build::<T>().into_inner(),
            _message: PhantomData,
        }
    }

    fn log(&self, buf: &mut Vec<u8>, msg: &T, ns: u64) -> io::Result<()> {
        self.log_encoded(buf, ns, |b| msg.encode(b))
    }

    /// Logs a message encoded beforehand.
    fn log_bytes(&self, bytes: &[u8], ns: u64) {
        self.raw
            .log_with_meta(bytes, PartialMetadata::with_log_time(ns));
    }

    /// Logs the message `encode` writes into `buf`.
    fn log_encoded<E: std::fmt::Display>(
        &self,
        buf: &mut Vec<u8>,
        ns: u64,
        encode: impl FnOnce(&mut Vec<u8>) -> Result<(), E>,
    ) -> io::Result<()> {
        buf.clear();
        encode(buf).map_err(|e| {
            io::Error::other(format!("cannot encode a {} message: {e}", self.raw.topic()))
        })?;
        self.raw
            .log_with_meta(buf, PartialMetadata::with_log_time(ns));
        Ok(())
    }
}

/// The MCAP writer of a run, with one Foxglove context of its own (so that runs in parallel
/// threads never share channels). The per-step messages are kept and refilled, so that a step
/// allocates nothing.
pub struct McapLog {
    _context: Arc<Context>,
    handle: Option<McapWriterHandle<BufWriter<FirstError<File>>>>,
    /// The first write error of the file, which the MCAP writer reports only as a failed write.
    write_error: Arc<std::sync::Mutex<Option<io::Error>>>,
    buf: Vec<u8>,
    tf: Topic<FrameTransforms>,
    calibration: Topic<CameraCalibration>,
    annotations: Topic<ImageAnnotations>,
    goal_annotations: Topic<ImageAnnotations>,
    trails_channel: Topic<ImageAnnotations>,
    twist: Topic<ServoTwist>,
    errors: Topic<ServoErrors>,
    weights: Topic<ServoWeights>,
    scene_channel: Topic<SceneUpdate>,
    path_channel: Topic<SceneUpdate>,
    events: Topic<Log>,
    image: Topic<CompressedImage>,
    /// `/filter/pose`, with the filtered estimator only (no channel otherwise), and its
    /// message's buffer.
    pose_belief: Option<(Topic<ServoPoseBelief>, ServoPoseBelief)>,
    /// The view of `/camera/image`, with its cadence (`None`: no images).
    renderer: Option<Renderer>,
    image_every: u32,
    /// The step of the next picture, and the last step pictured.
    next_image: u32,
    last_image: Option<u32>,
    /// The last picture rendered and the pose it was rendered from: sent again while no
    /// polygon corner moves by [`SAME_VIEW_PX`] from it.
    last_picture: Option<(Pose, CompressedImage)>,
    /// A sensor image with its tracks drawn, and each feature's last measured pixel.
    marked: Vec<u8>,
    last_measured: Vec<Option<Pixel>>,
    /// The last step logged and its camera pose (the last picture is of it).
    last_step: u32,
    last_pose: Pose,
    /// The truth's goal frame, for `/filter/pose`'s errors.
    goal_from_world: Pose,
    /// Steps logged so far: the cadence of the slower topics.
    records: u32,
    tf_message: FrameTransforms,
    calibration_message: CameraCalibration,
    /// The fields but the points of the true and measured points (`/camera/annotations`), of
    /// the goal points and of the trails.
    point_heads: [PointsAnnotation; 2],
    goal_head: PointsAnnotation,
    /// The image frame, a line loop drawn with the goal points (a feature leaving the view is
    /// seen crossing it).
    frame_head: PointsAnnotation,
    /// The image's width and height, pixels.
    image_size: (f64, f64),
    trails_head: PointsAnnotation,
    /// The planes' names, for `/weights`.
    plane_names: Vec<String>,
    /// The static scene (`/scene`), encoded once: it never changes.
    scene_bytes: Vec<u8>,
    path_message: SceneUpdate,
    path_stride: u32,
    trails: Vec<Vec<Point2>>,
    last_t: f64,
}

impl McapLog {
    pub fn create(
        path: &Path,
        scene: &Scene,
        law: &str,
        log_options: &LogOptions,
    ) -> io::Result<Self> {
        let context = Context::new();
        let options = McapWriteOptions::new()
            .compression(match log_options.compression {
                Compression::None => None,
                Compression::Lz4 => Some(McapCompression::Lz4),
                Compression::Zstd => Some(McapCompression::Zstd),
            })
            // The fastest levels; zstd on its own worker threads.
            .compression_level(1)
            .chunk_size(Some(1 << 20));
        let write_error = Arc::new(std::sync::Mutex::new(None));
        let file = FirstError {
            inner: super::create_new(path)?,
            error: Arc::clone(&write_error),
        };
        let handle = context
            .mcap_writer_with_options(options)
            // Chunks go straight to the file: a buffer of a chunk's size makes that a few large
            // writes a chunk instead of one every 8 KB.
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| io::Error::other(format!("cannot start {}: {e}", path.display())))?;
        // The provenance as metadata and the scene as read as an attachment: the file alone
        // says which run it is.
        let p = super::Provenance::of(scene);
        let metadata = [
            ("scene", p.scene),
            ("scene_sha256", p.scene_sha256),
            ("servo_version", p.servo_version),
            ("git_commit", p.git_commit),
            ("law", law.to_string()),
            ("seed", scene.noise.seed.to_string()),
            ("log_every", log_options.log_every.max(1).to_string()),
            ("image_every", log_options.image_every.to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let failed = |e: foxglove::FoxgloveError| {
            io::Error::other(format!("cannot write {}: {e}", path.display()))
        };
        handle.write_metadata("servo", metadata).map_err(failed)?;
        handle
            .attach(&foxglove::McapAttachment {
                log_time: 0,
                create_time: 0,
                name: "scene.toml".into(),
                media_type: "application/toml".into(),
                data: std::borrow::Cow::Borrowed(scene.source.as_bytes()),
            })
            .map_err(failed)?;
        let n = scene.features.len();
        let dots = |c: Option<Color>, size: f64| PointsAnnotation {
            r#type: points_annotation::Type::Points as i32,
            outline_color: c,
            fill_color: c,
            thickness: size,
            ..Default::default()
        };
        let lines = |c: Option<Color>, width: f64| PointsAnnotation {
            r#type: points_annotation::Type::LineList as i32,
            outline_color: c,
            thickness: width,
            ..Default::default()
        };
        let trails = lines(color(1.0, 0.45, 0.45, 0.9), 2.0);
        Ok(Self {
            tf: Topic::new(&context, "/tf"),
            calibration: Topic::new(&context, "/camera/calibration"),
            annotations: Topic::new(&context, "/camera/annotations"),
            goal_annotations: Topic::new(&context, "/camera/goal"),
            trails_channel: Topic::new(&context, "/camera/trails"),
            twist: Topic::new(&context, "/twist"),
            errors: Topic::new(&context, "/errors"),
            weights: Topic::new(&context, "/weights"),
            scene_channel: Topic::new(&context, "/scene"),
            path_channel: Topic::new(&context, "/camera_path"),
            events: Topic::new(&context, "/events"),
            image: Topic::new(&context, "/camera/image"),
            pose_belief: (scene.vision().estimator == crate::vision::EstimatorKind::Filtered).then(
                || {
                    let message = ServoPoseBelief {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        qw: 1.0,
                        qx: 0.0,
                        qy: 0.0,
                        qz: 0.0,
                        covariance: Vec::with_capacity(36),
                        error_translation_mm: 0.0,
                        expected_translation_mm: 0.0,
                        error_rotation_deg: 0.0,
                        expected_rotation_deg: 0.0,
                        nees: 0.0,
                    };
                    (Topic::new(&context, "/filter/pose"), message)
                },
            ),
            renderer: (log_options.image_every > 0).then(|| scene.renderer()),
            image_every: log_options.image_every,
            next_image: 0,
            last_image: None,
            last_picture: None,
            marked: Vec::new(),
            last_measured: vec![None; scene.features().len()],
            last_step: 0,
            last_pose: scene.world_from_start,
            goal_from_world: scene.world_from_goal.inverse(),
            records: 0,
            _context: context,
            handle: Some(handle),
            write_error,
            buf: Vec::with_capacity(1 << 16),
            tf_message: FrameTransforms {
                transforms: vec![
                    transform(0.0, "camera", &Pose::identity()),
                    transform(0.0, "goal_camera", &scene.world_from_goal),
                ],
            },
            calibration_message: calibration(&scene.camera),
            // Told apart by shape as well as colour (and from the planes' fills): measured red
            // dots, true white crosses drawn over them, goal blue hollow squares.
            point_heads: [
                lines(color(1.0, 1.0, 1.0, 1.0), 1.5),
                dots(color(1.0, 0.2, 0.2, 1.0), 5.0),
            ],
            goal_head: lines(color(0.25, 0.55, 1.0, 1.0), 1.5),
            frame_head: PointsAnnotation {
                r#type: points_annotation::Type::LineLoop as i32,
                outline_color: color(0.9, 0.9, 0.9, 1.0),
                thickness: 2.0,
                ..Default::default()
            },
            image_size: (scene.camera.width as f64, scene.camera.height as f64),
            trails_head: trails,
            plane_names: scene.planes.iter().map(|p| p.name.clone()).collect(),
            scene_bytes: encoded_scene(scene)?,
            path_message: path_update(),
            path_stride: 1,
            trails: vec![Vec::with_capacity(TRAIL_LEN); n],
            last_t: 0.0,
        })
    }

    fn write_step(&mut self, rec: &StepRecord) -> io::Result<()> {
        let t = rec.t;
        let ts = Some(stamp(t));
        let ns = stamp(t).total_nanos();
        self.last_t = t;
        let camera = fx_pose(rec.world_from_camera);
        let [moving, goal] = &mut self.tf_message.transforms[..] else {
            unreachable!("world -> camera and world -> goal_camera")
        };
        (moving.translation, moving.rotation) = (camera.position, camera.orientation);
        (moving.timestamp, goal.timestamp) = (ts, ts);
        self.tf.log(&mut self.buf, &self.tf_message, ns)?;
        self.calibration_message.timestamp = ts;
        self.calibration
            .log(&mut self.buf, &self.calibration_message, ns)?;
        self.log_annotations(rec, ns)?;
        let tw = rec.twist.to_array();
        self.twist.log(
            &mut self.buf,
            &ServoTwist {
                vx: tw[0],
                vy: tw[1],
                vz: tw[2],
                wx: tw[3],
                wy: tw[4],
                wz: tw[5],
            },
            ns,
        )?;
        self.errors.log(
            &mut self.buf,
            &ServoErrors {
                translation_m: rec.errors.translation,
                rotation_deg: rec.errors.rotation_deg,
                image_px: rec.errors.image_px,
                visible: rec.frame.measured.visible as u32,
            },
            ns,
        )?;
        self.log_weights(rec, ns)?;
        if let (Some((topic, message)), Some(b)) = (&mut self.pose_belief, &rec.pose_belief) {
            let (t, q) = (
                b.goal_from_camera_m.translation.vector,
                b.goal_from_camera_m.rotation,
            );
            (message.x, message.y, message.z) = (t.x, t.y, t.z);
            (message.qw, message.qx, message.qy, message.qz) = (q.w, q.i, q.j, q.k);
            message.covariance.clear();
            message
                .covariance
                .extend(b.covariance_m.transpose().iter().copied());
            let truth = self.goal_from_world * rec.world_from_camera;
            let trace = |at: usize| {
                (0..3)
                    .map(|k| b.covariance_m[(at + k, at + k)])
                    .sum::<f64>()
            };
            message.error_translation_mm = (t - truth.translation.vector).norm() * 1e3;
            message.expected_translation_mm = trace(0).sqrt() * 1e3;
            message.error_rotation_deg = q.angle_to(&truth.rotation).to_degrees();
            message.expected_rotation_deg = trace(3).sqrt().to_degrees();
            message.nees =
                crate::vision::filter::nees(&b.goal_from_camera_m, &b.covariance_m, &truth)
                    .unwrap_or(f64::NAN);
            topic.log(&mut self.buf, message, ns)?;
        }
        for e in rec.events {
            self.event(log::Level::Info, e)?;
        }
        let k = self.records;
        if k.is_multiple_of(SCENE_EVERY) {
            self.scene_channel.log_bytes(&self.scene_bytes, ns);
        }
        if k.is_multiple_of(self.path_stride) {
            let at = point3(&rec.world_from_camera.translation.vector);
            let path = self.path();
            path.push(at);
            if path.len() >= PATH_CAP {
                let mut k = 0;
                path.retain(|_| {
                    k += 1;
                    k % 2 == 1
                });
                self.path_stride *= 2;
            }
        }
        if k.is_multiple_of(PATH_EVERY) {
            self.log_path(ns)?;
        }
        if self.renderer.is_some() && rec.step >= self.next_image {
            match rec.image {
                Some(image) => self.log_sensor_image(rec.step, &image, rec.frame, rec.t)?,
                None => self.log_image(rec.step, rec.world_from_camera, rec.t)?,
            }
            self.next_image = (rec.step / self.image_every + 1) * self.image_every;
        } else if let (true, true, Some(image)) = (self.renderer.is_some(), rec.last, rec.image) {
            // The last frame the sensor saw (the view of a points scene is drawn at `close`).
            self.log_sensor_image(rec.step, &image, rec.frame, rec.t)?;
        }
        (self.last_step, self.last_pose) = (rec.step, *rec.world_from_camera);
        self.records += 1;
        Ok(())
    }

    /// `/camera/image`: the planes seen from `pose`, as a PNG (the last one again when the view
    /// is the same within [`SAME_VIEW_PX`]).
    fn log_image(&mut self, step: u32, pose: &Pose, t: f64) -> io::Result<()> {
        let Some(renderer) = &mut self.renderer else {
            return Ok(());
        };
        self.last_image = Some(step);
        let (ts, ns) = (Some(stamp(t)), stamp(t).total_nanos());
        if let Some((at, message)) = &mut self.last_picture {
            if renderer.same_view(at, pose, SAME_VIEW_PX) {
                message.timestamp = ts;
                return self.image.log(&mut self.buf, message, ns);
            }
        }
        let picture = renderer.render(pose);
        // An indexed PNG: a byte a pixel to filter and compress, not three.
        let png = encode_png(
            picture.width,
            picture.height,
            Some(picture.palette),
            picture.indices,
        )
        .map_err(|e| io::Error::other(format!("cannot encode the view at step {step}: {e}")))?;
        let message = CompressedImage {
            timestamp: ts,
            frame_id: "camera".into(),
            data: png.into(),
            format: "png".into(),
        };
        let (_, message) = self.last_picture.insert((*pose, message));
        self.image.log(&mut self.buf, message, ns)
    }

    /// `/camera/image` of a sensor that measures on images: the frame it measured on, as a
    /// grey PNG, each track drawn on it (a white cross ringed in black where it is tracked, a
    /// black cross where it was lost on this frame, at its feature's last measured pixel).
    fn log_sensor_image(
        &mut self,
        step: u32,
        image: &SensorImage,
        frame: &Frame,
        t: f64,
    ) -> io::Result<()> {
        self.last_image = Some(step);
        let (ts, ns) = (Some(stamp(t)), stamp(t).total_nanos());
        self.marked.clear();
        self.marked.extend_from_slice(image.luma);
        let (w, h) = (image.width as i64, image.height as i64);
        let mut plot = |x: i64, y: i64, v: u8| {
            if (0..w).contains(&x) && (0..h).contains(&y) {
                self.marked[(y * w + x) as usize] = v;
            }
        };
        for (f, px) in frame.measured.px.iter().enumerate() {
            if let Some(px) = px {
                self.last_measured[f] = Some(*px);
            }
            let (value, at) = match (px, image.lost.get(f).copied().unwrap_or(false)) {
                (Some(px), _) => (255, *px),
                (None, true) => match self.last_measured[f] {
                    Some(px) => (0, px),
                    None => continue,
                },
                (None, false) => continue,
            };
            // The pixel whose square holds the point (centres at + 0.5).
            let (x, y) = (at.x.floor() as i64, at.y.floor() as i64);
            for d in -4i64..=4 {
                if value == 255 {
                    for s in [-1, 1] {
                        plot(x + d, y + s, 0);
                        plot(x + s, y + d, 0);
                    }
                }
            }
            for d in -4i64..=4 {
                plot(x + d, y, value);
                plot(x, y + d, value);
            }
        }
        let png = encode_png(image.width, image.height, None, &self.marked).map_err(|e| {
            io::Error::other(format!("cannot encode the image at step {step}: {e}"))
        })?;
        let message = CompressedImage {
            timestamp: ts,
            frame_id: "camera".into(),
            data: png.into(),
            format: "png".into(),
        };
        self.image.log(&mut self.buf, &message, ns)
    }

    /// `/weights`: a row for each plane weighed at this step, in their order.
    fn log_weights(&mut self, rec: &StepRecord, ns: u64) -> io::Result<()> {
        let names = &self.plane_names;
        self.weights.log_encoded(&mut self.buf, ns, |b| {
            protobuf::encode_weights(b, rec.weights, names);
            Ok::<_, std::convert::Infallible>(())
        })
    }

    /// `/camera_path`: the path so far as one line strip.
    fn log_path(&mut self, ns: u64) -> io::Result<()> {
        self.path_channel.log(&mut self.buf, &self.path_message, ns)
    }

    /// The stored path (the line strip of `/camera_path`).
    fn path(&mut self) -> &mut Vec<Point3> {
        &mut self.path_message.entities[0].lines[0].points
    }

    /// The image annotations: measured and true points every step; the goal points (which do
    /// not move) with the static scene; the trails when they grow, as one line list. Splitting
    /// them keeps the per-step message small: the trails resent with every step's points would
    /// be half the cost of the log.
    fn log_annotations(&mut self, rec: &StepRecord, ns: u64) -> io::Result<()> {
        let ts = Some(stamp(rec.t));
        // Encoded straight from the frame's pixels.
        let [truth, measured] = &mut self.point_heads;
        (truth.timestamp, measured.timestamp) = (ts, ts);
        self.annotations.log_encoded(&mut self.buf, ns, |b| {
            protobuf::encode_list(b, measured, pixels(&rec.frame.measured.px))?;
            protobuf::encode_list(b, truth, crosses(&rec.frame.true_px))
        })?;
        if self.records.is_multiple_of(SCENE_EVERY) {
            let goal = &mut self.goal_head;
            goal.timestamp = ts;
            let frame = &mut self.frame_head;
            frame.timestamp = ts;
            let (w, h) = self.image_size;
            self.goal_annotations.log_encoded(&mut self.buf, ns, |b| {
                protobuf::encode_list(b, goal, squares(rec.goal_px))?;
                protobuf::encode_list(b, frame, |out| {
                    for (x, y) in [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)] {
                        out.push(x, y);
                    }
                })
            })?;
        }
        let grows = self.records.is_multiple_of(TRAIL_EVERY);
        for (f, trail) in self.trails.iter_mut().enumerate() {
            match rec.frame.measured.px[f] {
                None => trail.clear(),
                Some(p) if grows => {
                    if trail.len() == TRAIL_LEN {
                        trail.remove(0);
                    }
                    trail.push(Point2 { x: p.x, y: p.y });
                }
                Some(_) => {}
            }
        }
        if grows {
            let head = &mut self.trails_head;
            head.timestamp = ts;
            let trails = &self.trails;
            self.trails_channel.log_encoded(&mut self.buf, ns, |b| {
                protobuf::encode_list(b, head, |out| {
                    for segment in trails.iter().flat_map(|t| t.windows(2)) {
                        out.push(segment[0].x, segment[0].y);
                        out.push(segment[1].x, segment[1].y);
                    }
                })
            })?;
        }
        Ok(())
    }

    /// Logs how the run ended (or any other event) on `/events`.
    fn event(&mut self, level: log::Level, message: &str) -> io::Result<()> {
        let msg = Log {
            timestamp: Some(stamp(self.last_t)),
            level: level as i32,
            message: message.into(),
            name: "servo".into(),
            ..Default::default()
        };
        self.events
            .log(&mut self.buf, &msg, stamp(self.last_t).total_nanos())
    }

    /// Draws the reconstructed planes (section 5) on `/scene` in the goal camera frame: each
    /// plane's goal-image features back-projected onto its estimated plane (magenta), beside the
    /// true feature points. They coincide up to the one unknown scale of `desired_depth`.
    fn reconstruction(
        &mut self,
        scene: &Scene,
        planes: &[crate::control::PlaneReconstruction],
    ) -> io::Result<()> {
        if planes.is_empty() {
            return Ok(());
        }
        let entities = reconstruction_entities(scene, planes);
        let ns = stamp(self.last_t).total_nanos();
        self.scene_channel.log(
            &mut self.buf,
            &SceneUpdate {
                deletions: vec![],
                entities,
            },
            ns,
        )
    }

    /// Writes the final path and closes the file (summary and indexes).
    fn close(mut self) -> io::Result<()> {
        let ns = stamp(self.last_t).total_nanos();
        if self.records > 0 && self.last_image != Some(self.last_step) {
            let (step, pose) = (self.last_step, self.last_pose);
            self.log_image(step, &pose, self.last_t)?;
        }
        self.log_path(ns)?;
        if let Some(h) = self.handle.take() {
            let closed = h
                .close()
                .map_err(|e| finish_error(&e))
                .and_then(|w| w.into_inner().map(drop).map_err(|e| e.into_error()));
            // The file's own first write error names the cause better than the writer's.
            let first = self
                .write_error
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take();
            if let Some(e) = first {
                return Err(io::Error::new(
                    e.kind(),
                    format!("cannot write run.mcap: {e}"),
                ));
            }
            closed?;
        }
        Ok(())
    }
}

/// A file that keeps its first write error for the report, which the MCAP writer replaces by
/// its own ("attempted another write after a write method failed").
struct FirstError<W> {
    inner: W,
    error: Arc<std::sync::Mutex<Option<io::Error>>>,
}

impl<W> FirstError<W> {
    fn keep<T>(&self, r: io::Result<T>) -> io::Result<T> {
        if let Err(e) = &r {
            let mut first = self.error.lock().unwrap_or_else(|e| e.into_inner());
            if first.is_none() {
                *first = Some(io::Error::new(e.kind(), e.to_string()));
            }
        }
        r
    }
}

impl<W: io::Write> io::Write for FirstError<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let r = self.inner.write(buf);
        self.keep(r)
    }

    fn flush(&mut self) -> io::Result<()> {
        let r = self.inner.flush();
        self.keep(r)
    }
}

impl<W: io::Seek> io::Seek for FirstError<W> {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        let r = self.inner.seek(pos);
        self.keep(r)
    }
}

/// The error of closing `run.mcap`, named by its cause: the I/O error in its chain of sources
/// (a full disk, a file-size limit) with its kind, or else the library's own message.
fn finish_error(e: &(dyn std::error::Error + 'static)) -> io::Error {
    let mut cause = Some(e);
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<io::Error>() {
            return io::Error::new(io.kind(), format!("cannot finish run.mcap: {io}"));
        }
        cause = c.source();
    }
    io::Error::other(format!("cannot finish run.mcap: {e}"))
}

/// The measured pixels of `v`, as Foxglove points.
fn pixels(v: &[Option<crate::geometry::Pixel>]) -> impl FnOnce(&mut protobuf::Points) + '_ {
    move |out| {
        for p in v.iter().flatten() {
            out.push(p.x, p.y);
        }
    }
}

/// Half the size of a true point's cross and of a goal point's square, pixels.
const MARK_HALF_PX: f64 = 5.0;

/// A cross on every pixel of `v`, as the two segments of a line list.
fn crosses(v: &[Option<crate::geometry::Pixel>]) -> impl FnOnce(&mut protobuf::Points) + '_ {
    move |out| {
        let r = MARK_HALF_PX;
        for p in v.iter().flatten() {
            out.push(p.x - r, p.y - r);
            out.push(p.x + r, p.y + r);
            out.push(p.x - r, p.y + r);
            out.push(p.x + r, p.y - r);
        }
    }
}

/// A hollow square about every pixel of `v`, as the four sides of a line list.
fn squares(v: &[Option<crate::geometry::Pixel>]) -> impl FnOnce(&mut protobuf::Points) + '_ {
    move |out| {
        let r = MARK_HALF_PX;
        for p in v.iter().flatten() {
            let c = [(-r, -r), (r, -r), (r, r), (-r, r)];
            for k in 0..4 {
                let (a, b) = (c[k], c[(k + 1) % 4]);
                out.push(p.x + a.0, p.y + a.1);
                out.push(p.x + b.0, p.y + b.1);
            }
        }
    }
}

impl RunWriter for McapLog {
    fn record(&mut self, rec: &StepRecord) -> io::Result<()> {
        self.write_step(rec)
    }

    /// The reconstructed planes on `/scene`, how the run ended on `/events`, then the final
    /// path and the file's summary and indexes.
    fn finish(mut self: Box<Self>, end: &RunEnd) -> io::Result<()> {
        self.reconstruction(end.scene, end.reconstruction)?;
        self.event(end.level, end.message)?;
        self.close()
    }
}

/// An 8-bit PNG of `width x height` bytes `data`: palette indices into `palette` (RGB triples),
/// or grey levels without one; fast compression, `Sub` filter.
fn encode_png(
    width: u32,
    height: u32,
    palette: Option<&[u8]>,
    data: &[u8],
) -> Result<Vec<u8>, png::EncodingError> {
    let mut png = Vec::with_capacity(1 << 16);
    let mut encoder = png::Encoder::new(&mut png, width, height);
    match palette {
        Some(palette) => {
            encoder.set_color(png::ColorType::Indexed);
            encoder.set_palette(palette);
        }
        None => encoder.set_color(png::ColorType::Grayscale),
    }
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    encoder.set_filter(png::FilterType::Sub);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(data)?;
    writer.finish()?;
    Ok(png)
}
