//! The writer thread of a run's logs. The loop copies each step into a batch of buffers and goes
//! on; full batches go to the writer, which formats and writes the CSV tables and the MCAP file
//! in step order (so the bytes are those of writing in the loop) and hands them back. The
//! batches are a fixed pool made at the start: a loop faster than its writer waits for one to
//! come back rather than buffering the run.

use super::run_writer::{run_writers, RunEnd, RunWriter};
use super::LogOptions;
use crate::control::{PlaneReconstruction, TwistSource};
use crate::geometry::Pixel;
use crate::geometry::{Pose, Twist};
use crate::scene::Scene;
use crate::sim::{Errors, Recorder, StepRecord};
use crate::vision::WeightRow;
use crate::world::{Frame, SensorImage};
use foxglove::schemas::log::Level;
use std::io;
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::thread::JoinHandle;

/// Steps handed over at once (one wake-up of the writer for that many steps, not one a step),
/// and the batches made at the start. They go back and forth: the loop fills one while the
/// writer writes the others, and waits for one to come back when it is `POOL - 1` batches
/// ahead. So the loop never allocates, and memory stays flat (about 1 MB for 100 features).
const BATCH: usize = 16;
const POOL: usize = 8;

/// Every log of a run (`steps.csv`, `features.csv`, `weights.csv`, `run.mcap`), written by a
/// thread of its own. Dropped without [`RunLog::finish`], it stops the writer and waits for it
/// (the folder, never committed, is then removed).
pub struct RunLog {
    to_writer: Option<SyncSender<Message>>,
    recycled: Receiver<Box<Batch>>,
    writer: Option<JoinHandle<io::Result<()>>>,
    /// The steps not handed over yet.
    batch: Box<Batch>,
    /// Steps logged: every `log_every`-th, those with events, and the last.
    log_every: u32,
    /// Whether the step after the batch's last (`steps[len]`) holds the latest step, not
    /// logged (yet): logged at the end if it was the last.
    staged: bool,
    /// `/camera/image`'s period, steps (0: none), and the first step of the next period: a
    /// sensor image is copied for the writer only for the steps it shows (the first kept step
    /// of each period, and the last).
    image_every: u32,
    next_image: u32,
}

enum Message {
    Steps(Box<Batch>),
    Finish(Box<End>),
}

/// The end of the run: the reconstructed planes (drawn from the scene's goal view) and how it
/// ended, for `/scene` and `/events`.
struct End {
    scene: Scene,
    reconstruction: Vec<PlaneReconstruction>,
    level: Level,
    message: String,
}

/// Consecutive steps: the first `len` of `steps`, and the first `images_used` of `images`,
/// the sensor images of the steps that carry one (those `/camera/image` shows), in step order.
struct Batch {
    steps: Vec<Snapshot>,
    len: usize,
    images: Vec<OwnedImage>,
    images_used: usize,
}

impl Batch {
    fn new(scene: &Scene) -> Self {
        Self {
            steps: (0..BATCH).map(|_| Snapshot::new(scene)).collect(),
            len: 0,
            images: Vec::new(),
            images_used: 0,
        }
    }

    /// Empties the batch for the next steps.
    fn clear(&mut self) {
        self.len = 0;
        self.images_used = 0;
        for step in &mut self.steps {
            step.image = None;
        }
    }

    fn is_full(&self) -> bool {
        self.len == self.steps.len()
    }

    /// Copies `rec` into the slot after the batch's steps, not counted in yet, with its sensor
    /// image when `with_image` (the images' buffers are kept from batch to batch).
    fn stage(&mut self, rec: &StepRecord, with_image: bool) {
        let slot = &mut self.steps[self.len];
        slot.fill(rec);
        // A step staged there before and not kept gives its image back: it was the last taken.
        if slot.image.take().is_some() {
            self.images_used -= 1;
        }
        if let (true, Some(image)) = (with_image, rec.image) {
            let i = self.images_used;
            match self.images.get_mut(i) {
                Some(own) => own.fill(&image),
                None => self.images.push(OwnedImage::of(&image)),
            }
            slot.image = Some(i);
            self.images_used += 1;
        }
    }

    /// Counts the staged step in.
    fn keep(&mut self) {
        self.len += 1;
    }
}

/// An owned copy of a [`StepRecord`].
struct Snapshot {
    step: u32,
    t: f64,
    pose: Pose,
    twist: Twist,
    commanded: Twist,
    errors: Errors,
    frame: Frame,
    goal_px: Vec<Option<Pixel>>,
    weights: Vec<WeightRow>,
    source: TwistSource,
    pose_belief: Option<crate::control::PoseBelief>,
    events: Vec<String>,
    /// Whether this is the run's final row.
    last: bool,
    /// Its sensor image, when it carries one: an index into its batch's images.
    image: Option<usize>,
}

impl Snapshot {
    /// Buffers large enough for a step of `scene`.
    fn new(scene: &Scene) -> Self {
        let n = scene.features.len();
        Self {
            step: 0,
            t: 0.0,
            pose: Pose::identity(),
            twist: Twist::zeros(),
            commanded: Twist::zeros(),
            errors: Errors {
                translation: f64::NAN,
                rotation_deg: f64::NAN,
                image_px: f64::NAN,
            },
            frame: Frame::with_features(n),
            goal_px: Vec::with_capacity(n),
            weights: Vec::with_capacity(scene.planes.len()),
            source: TwistSource::None,
            pose_belief: None,
            events: Vec::new(),
            last: false,
            image: None,
        }
    }

    /// Copies `rec` into these buffers (no allocation when they are large enough, which they
    /// are but for an event's text).
    fn fill(&mut self, rec: &StepRecord) {
        self.step = rec.step;
        self.t = rec.t;
        self.pose = *rec.world_from_camera;
        self.twist = *rec.twist;
        self.commanded = *rec.commanded;
        self.errors = rec.errors;
        copy_into(&mut self.frame.true_px, &rec.frame.true_px);
        copy_into(&mut self.frame.measured.px, &rec.frame.measured.px);
        copy_into(&mut self.frame.out_of_view, &rec.frame.out_of_view);
        self.frame.measured.visible = rec.frame.measured.visible;
        copy_into(&mut self.goal_px, rec.goal_px);
        copy_into(&mut self.weights, rec.weights);
        self.source = rec.source;
        self.pose_belief = rec.pose_belief;
        copy_into(&mut self.events, rec.events);
        self.last = rec.last;
    }

    /// The step, its image (if any) from its batch's `images`.
    fn record<'a>(&'a self, images: &'a [OwnedImage]) -> StepRecord<'a> {
        StepRecord {
            step: self.step,
            t: self.t,
            world_from_camera: &self.pose,
            twist: &self.twist,
            commanded: &self.commanded,
            errors: self.errors,
            frame: &self.frame,
            goal_px: &self.goal_px,
            weights: &self.weights,
            source: self.source,
            pose_belief: self.pose_belief,
            events: &self.events,
            last: self.last,
            image: self.image.map(|i| images[i].view()),
        }
    }
}

/// A copy of a [`SensorImage`] for the writer thread.
#[derive(Debug, Clone)]
struct OwnedImage {
    luma: Vec<u8>,
    width: u32,
    height: u32,
    lost: Vec<bool>,
}

impl OwnedImage {
    fn of(image: &SensorImage) -> Self {
        Self {
            luma: image.luma.to_vec(),
            width: image.width,
            height: image.height,
            lost: image.lost.to_vec(),
        }
    }

    fn fill(&mut self, image: &SensorImage) {
        copy_into(&mut self.luma, image.luma);
        copy_into(&mut self.lost, image.lost);
        (self.width, self.height) = (image.width, image.height);
    }

    fn view(&self) -> SensorImage<'_> {
        SensorImage {
            luma: &self.luma,
            width: self.width,
            height: self.height,
            lost: &self.lost,
        }
    }
}

/// `dst = src`, reusing `dst`'s buffer (and its elements' buffers: `clone_from`).
fn copy_into<T: Clone>(dst: &mut Vec<T>, src: &[T]) {
    dst.truncate(src.len());
    let kept = dst.len();
    dst.clone_from_slice(&src[..kept]);
    dst.extend_from_slice(&src[kept..]);
}

impl RunLog {
    /// Creates the CSV tables and `run.mcap` of a run of `law` in `dir` (errors come back here)
    /// and starts the writer thread.
    pub fn create(
        dir: &std::path::Path,
        scene: &Scene,
        law: &str,
        options: &LogOptions,
    ) -> io::Result<Self> {
        let writers = run_writers(dir, scene, law, options)?;
        let (to_writer, input) = mpsc::sync_channel(POOL);
        let (recycle, recycled) = mpsc::channel();
        for _ in 1..POOL {
            let _ = recycle.send(Box::new(Batch::new(scene)));
        }
        let folder = dir.to_path_buf();
        let writer = std::thread::Builder::new()
            .name("servo-log".into())
            .spawn(move || {
                // Every error of the writer names the folder it was writing.
                write(writers, input, recycle).map_err(|e| {
                    io::Error::new(
                        e.kind(),
                        format!("cannot write the logs in {}: {e}", folder.display()),
                    )
                })
            })?;
        Ok(Self {
            to_writer: Some(to_writer),
            recycled,
            writer: Some(writer),
            batch: Box::new(Batch::new(scene)),
            log_every: options.log_every.max(1),
            staged: false,
            image_every: options.image_every,
            next_image: 0,
        })
    }

    /// Writes the end of the run (the reconstructed planes on `/scene`, how it ended on
    /// `/events`), waits for the writer to close every file, and returns its first error.
    pub fn finish(
        mut self,
        scene: &Scene,
        reconstruction: Vec<PlaneReconstruction>,
        level: Level,
        message: String,
    ) -> io::Result<()> {
        if std::mem::take(&mut self.staged) {
            self.batch.keep(); // the last step
        }
        let sent = self.hand_over().and_then(|()| {
            self.send(Message::Finish(Box::new(End {
                scene: scene.clone(),
                reconstruction,
                level,
                message,
            })))
        });
        self.stop()?;
        sent
    }

    /// Sends the steps not handed over yet, and takes back a batch to fill (waiting for the
    /// writer to finish one when all are in its hands).
    fn hand_over(&mut self) -> io::Result<()> {
        if self.batch.len == 0 {
            return Ok(());
        }
        let Ok(mut next) = self.recycled.recv() else {
            // The writer stopped on an error: that error is the one to report.
            self.stop()?;
            return Err(io::Error::other("the log writer stopped early"));
        };
        next.clear();
        let full = std::mem::replace(&mut self.batch, next);
        self.send(Message::Steps(full))
    }

    fn send(&mut self, msg: Message) -> io::Result<()> {
        let Some(to_writer) = &self.to_writer else {
            return Err(io::Error::other("the log writer has stopped"));
        };
        if to_writer.send(msg).is_ok() {
            return Ok(());
        }
        // The writer stopped on an error: that error is the one to report.
        self.stop()?;
        Err(io::Error::other("the log writer stopped early"))
    }

    /// Closes the queue and waits for the writer: its result.
    fn stop(&mut self) -> io::Result<()> {
        self.to_writer = None;
        match self.writer.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(io::Error::other("the log writer panicked")),
        }
    }
}

impl Recorder for RunLog {
    fn record(&mut self, rec: &StepRecord) -> io::Result<()> {
        let kept = rec.step.is_multiple_of(self.log_every) || !rec.events.is_empty();
        let shown = self.image_every > 0 && kept && rec.step >= self.next_image;
        if shown {
            self.next_image = (rec.step / self.image_every + 1) * self.image_every;
        }
        self.batch
            .stage(rec, self.image_every > 0 && (shown || rec.last));
        self.staged = !kept;
        if !self.staged {
            self.batch.keep();
            if self.batch.is_full() {
                self.hand_over()?;
            }
        }
        Ok(())
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

/// The writer thread: every step in order to every format, then the end of the run. Each
/// batch goes back to the loop once written. A queue closed without [`Message::Finish`] is a
/// run given up (its folder is removed): nothing more is written. One thread serves every
/// format (docs/performance.md, "The log thread").
fn write(
    mut writers: Vec<Box<dyn RunWriter>>,
    input: Receiver<Message>,
    recycle: Sender<Box<Batch>>,
) -> io::Result<()> {
    for msg in input {
        match msg {
            Message::Steps(batch) => {
                for snapshot in &batch.steps[..batch.len] {
                    let rec = snapshot.record(&batch.images);
                    for w in &mut writers {
                        w.record(&rec)?;
                    }
                }
                // The loop may have finished already; then the buffers are simply dropped.
                let _ = recycle.send(batch);
            }
            Message::Finish(end) => {
                let end = RunEnd {
                    scene: &end.scene,
                    reconstruction: &end.reconstruction,
                    level: end.level,
                    message: &end.message,
                };
                for w in writers {
                    w.finish(&end)?;
                }
                return Ok(());
            }
        }
    }
    Ok(())
}
