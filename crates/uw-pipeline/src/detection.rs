//! The detector on its own thread behind a bounded queue.

use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Instant;

use uw_core::{Detection, Detector, ImageFrame, StageErrorKind, Timestamp};

/// What the worker sends back for one frame.
pub struct DetectionResult {
    pub frame_index: usize,
    pub stamp: Timestamp,
    /// The boxes, or what the detector said with the kind of its error.
    pub detections: Result<Vec<Detection>, (StageErrorKind, String)>,
    pub seconds: f64,
}

pub struct DetectionWorker {
    jobs: Option<SyncSender<(usize, ImageFrame)>>,
    results: Receiver<DetectionResult>,
    handle: Option<JoinHandle<()>>,
}

impl DetectionWorker {
    pub fn spawn(mut detector: Box<dyn Detector>, queue: usize) -> std::io::Result<Self> {
        let (jobs, job_rx) = mpsc::sync_channel::<(usize, ImageFrame)>(queue);
        // Results are small and must never block the worker.
        let (result_tx, results) = mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("uwnav-detect".into())
            .spawn(move || {
                for (frame_index, frame) in job_rx {
                    let started = Instant::now();
                    let detections = detector.detect(&frame).map_err(|e| (e.kind, e.to_string()));
                    let result = DetectionResult {
                        frame_index,
                        stamp: frame.stamp,
                        detections,
                        seconds: started.elapsed().as_secs_f64(),
                    };
                    if result_tx.send(result).is_err() {
                        return;
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(jobs),
            results,
            handle: Some(handle),
        })
    }

    /// Offers a frame; `false` when the queue is full (the frame is skipped) or the worker
    /// has stopped.
    pub fn offer(&self, frame_index: usize, frame: &ImageFrame) -> bool {
        match &self.jobs {
            Some(jobs) => match jobs.try_send((frame_index, frame.clone())) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            },
            None => false,
        }
    }

    /// Sends a frame and waits for its result (lockstep mode).
    pub fn run_now(&self, frame_index: usize, frame: &ImageFrame) -> Option<DetectionResult> {
        self.jobs
            .as_ref()?
            .send((frame_index, frame.clone()))
            .ok()?;
        self.results.recv().ok()
    }

    /// Results that are ready, without waiting.
    pub fn ready(&self) -> Vec<DetectionResult> {
        self.results.try_iter().collect()
    }

    /// Closes the queue, waits for the frames in it and returns their results.
    pub fn finish(mut self) -> Vec<DetectionResult> {
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            // A detector that panicked has produced its last result; what came before stays.
            let _ = h.join();
        }
        self.results.try_iter().collect()
    }
}
