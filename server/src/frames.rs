//! Camera frames to steps, off the async workers. A door hands a frame over
//! ([`Frames::submit`]) and goes on; a pool of threads reads it (JPEG, PNG or raw pixels),
//! finds the session's tags in it, and steps the session with the points they give. The
//! step's outcome leaves through the engine's outbox like any other, with the detections in
//! the result; a door that waits for it (HTTP) is told too.
//!
//! A session keeps at most one frame waiting: a newer frame takes the place of one that
//! has not been read yet, which is dropped (counted in the session's `frames`, and its
//! sender, if it waits, told `superseded`). A session's frames are read one at a time, in
//! order; different sessions' at once, one per thread. Nothing here takes a lock that a
//! measurement of points takes: a camera's slow frame never delays a step of points.
//!
//! While someone watches a session, its latest frame is also kept, small
//! (`crate::frame_view`), for the dashboard.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Instant;

use dashmap::DashMap;
use proto::compact::Reply;
use proto::frame::FrameHeader;
use proto::{StepResult, TagDetection};
use servo_vision::Detection;
use tokio::sync::oneshot;

pub use crate::camera_frame::Frame;
use crate::engine::Engine;
use crate::error::ServiceError;
use crate::frame_view::{FrameViews, View};
use crate::session::vision::Fate;

/// The most bytes a frame may have (a 4K RGB frame is 25 MB): a bound on what a sender can
/// make the service hold.
pub const MAX_FRAME_BYTES: usize = 32 << 20;

/// What the sender of a frame is told.
pub type Answer = oneshot::Sender<Result<StepResult, ServiceError>>;

struct Job {
    frame: Frame,
    answer: Option<Answer>,
}

/// One session's place in the pipeline: its frame waiting, if any, and whether a thread
/// has the session in hand (so that its frames go one at a time).
struct Slot {
    id: String,
    waiting: Mutex<Option<Job>>,
    queued: AtomicBool,
}

pub struct Frames {
    engine: Arc<Engine>,
    slots: DashMap<String, Arc<Slot>>,
    queue: Mutex<Option<mpsc::Sender<Arc<Slot>>>>,
    threads: Mutex<Vec<std::thread::JoinHandle<()>>>,
    views: FrameViews,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Frames {
    /// The pipeline for `engine`'s sessions, on `threads` threads.
    pub fn start(engine: Arc<Engine>, threads: usize) -> std::io::Result<Arc<Self>> {
        let (queue, taken) = mpsc::channel::<Arc<Slot>>();
        let frames = Arc::new(Self {
            engine,
            slots: DashMap::new(),
            queue: Mutex::new(Some(queue)),
            threads: Mutex::new(Vec::new()),
            views: FrameViews::default(),
        });
        let taken = Arc::new(Mutex::new(taken));
        for k in 0..threads.max(1) {
            let (weak, taken) = (Arc::downgrade(&frames), taken.clone());
            let thread = std::thread::Builder::new()
                .name(format!("frames-{k}"))
                .spawn(move || {
                    loop {
                        let next = lock(&taken).recv();
                        let (Ok(slot), Some(frames)) = (next, weak.upgrade()) else {
                            return;
                        };
                        frames.drain(&slot);
                    }
                })?;
            lock(&frames.threads).push(thread);
        }
        Ok(frames)
    }

    /// Stops the threads once the frames in hand are read (the service is stopping).
    pub fn stop(&self) {
        lock(&self.queue).take();
        for thread in lock(&self.threads).drain(..) {
            let _ = thread.join();
        }
    }

    /// Queues a frame of session `id`, to be read and stepped; `answer` is told the
    /// outcome. Refused at once when the session does not take frames.
    pub fn submit(
        &self,
        id: &str,
        frame: Frame,
        answer: Option<Answer>,
    ) -> Result<(), ServiceError> {
        let vision = self.engine.vision_of(id, "images")?;
        vision.count(Fate::Received);
        let slot = self
            .slots
            .entry(id.to_string())
            .or_insert_with(|| {
                Arc::new(Slot {
                    id: id.to_string(),
                    waiting: Mutex::new(None),
                    queued: AtomicBool::new(false),
                })
            })
            .clone();
        let replaced = lock(&slot.waiting).replace(Job { frame, answer });
        if let Some(old) = replaced {
            vision.count(Fate::Dropped);
            if let Some(answer) = old.answer {
                let _ = answer.send(Err(ServiceError::Superseded(id.to_string())));
            }
        }
        if !slot.queued.swap(true, Ordering::AcqRel)
            && let Some(queue) = lock(&self.queue).as_ref()
        {
            let _ = queue.send(slot);
        }
        Ok(())
    }

    /// The latest frame of session `id` kept while it was watched.
    pub fn view(&self, id: &str) -> Option<Arc<View>> {
        self.views.get(id)
    }

    /// Reads the session's frames until none waits.
    fn drain(&self, slot: &Slot) {
        loop {
            let job = lock(&slot.waiting).take();
            let Some(job) = job else {
                slot.queued.store(false, Ordering::Release);
                // A frame that came between the look and the flag would wait for the next
                // one: look again.
                if lock(&slot.waiting).is_some() && !slot.queued.swap(true, Ordering::AcqRel) {
                    continue;
                }
                if self.engine.vision(&slot.id).is_none() {
                    self.slots.remove(&slot.id);
                    self.views.forget(&slot.id);
                }
                return;
            };
            let outcome = self.step(&slot.id, &job.frame);
            if let Some(answer) = job.answer {
                let _ = answer.send(outcome);
            }
        }
    }

    /// One frame: read, its tags found, the session stepped with their points.
    fn step(&self, id: &str, frame: &Frame) -> Result<StepResult, ServiceError> {
        let h = &frame.header;
        let Some(vision) = self.engine.vision(id) else {
            return Err(ServiceError::UnknownSession(id.to_string()));
        };
        let refuse = |e: ServiceError| {
            vision.count(Fate::Refused);
            self.engine
                .refuse_unread(id, Some(h.seq), e.detail(), Reply::Json);
            e
        };
        let image = decode(h, &frame.image).map_err(refuse)?;
        let now = Instant::now();
        if self.views.due(id, now) && self.engine.watched(id) {
            self.views.keep(id, h.seq, &image, now);
        }
        let seen = vision
            .vision
            .measure_image(h, &image)
            .map_err(|e| refuse(ServiceError::InvalidPayload(e.to_string())))?;
        let (m, detections) = (seen.measurement, seen.detections);
        // Counted, stepped or refused, by the session.
        self.engine
            .step_frame(id, &m, detections.iter().map(wire).collect(), frame)
    }
}

/// A frame's image, grey.
pub(crate) fn decode(
    h: &FrameHeader,
    bytes: &[u8],
) -> Result<servo_vision::GrayImage, ServiceError> {
    servo_vision::session::decode(h, bytes).map_err(|e| ServiceError::BadImage(e.to_string()))
}

fn wire(d: &Detection) -> TagDetection {
    TagDetection {
        id: d.id,
        corners: d.corners,
        centre: d.centre,
        decision_margin: d.decision_margin,
        hamming: d.hamming,
    }
}
