//! The video camera's placer: each pose result through the pipeline (placed on the floor by
//! the calibration in use, tracked, or carried on frames without pose) and out through the
//! `FramePublisher`; a refined calibration is adopted as it comes, and the video's counters
//! are copied into health.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use node::Health;
use perception::track::Tracker;
use proto::Person;
use site::{CameraConfig, GridGeometry};
use tokio::sync::mpsc::Receiver;

use super::pose::PoseFrame;
use crate::calibrate::Calibration;
use crate::pipeline::Pipeline;
use crate::publish::FramePublisher;
use crate::video::VideoStats;

/// Places, tracks and publishes the pose thread's results.
pub(super) struct Placer {
    pipeline: Pipeline,
    /// The camera at the calibration's image size (a refined calibration's model is made
    /// from it).
    cam: CameraConfig,
    health: Arc<Health>,
    video: Arc<VideoStats>,
    skipped: Arc<AtomicU64>,
}

impl Placer {
    /// Camera `cam` placed by `cal`, dropping people off `floor`; `video` and `skipped`
    /// are the source's and the pose thread's counters.
    pub fn new(
        cal: &Calibration,
        cam: &CameraConfig,
        floor: GridGeometry,
        health: Arc<Health>,
        video: Arc<VideoStats>,
        skipped: Arc<AtomicU64>,
    ) -> Placer {
        let mut cam = cam.clone();
        (cam.width, cam.height) = (cal.width, cal.height);
        // MoveNet's keypoint scores run lower than the simulator's: a lower bar for confident.
        let tracker = Tracker::new(1.0, 1.0).with_scores(0.35, 0.15);
        let pipeline = Pipeline::new(cal.camera_model(&cam)).within(floor).with_tracker(tracker);
        report_calibration(&health, cal);
        Placer { pipeline, cam, health, video, skipped }
    }

    /// Until the frame budget is spent or the pose thread ends; its error ends this too.
    pub async fn run(
        &mut self,
        mut rx: Receiver<Result<PoseFrame, String>>,
        out: &mut FramePublisher,
    ) -> anyhow::Result<()> {
        while !out.spent() {
            let Some(item) = rx.recv().await else { break };
            let pf = item.map_err(|e| anyhow::anyhow!(e))?;
            self.report_video();
            if let Some(c) = &pf.calibration {
                self.adopt(c);
            }
            let people = self.place(&pf);
            out.publish(pf.stamp_ns, people, pf.read_at).await;
        }
        Ok(())
    }

    fn place(&mut self, pf: &PoseFrame) -> Vec<Person> {
        if pf.carried {
            return self.pipeline.carry(pf.t_s);
        }
        let seen = pf.keypoints.iter().zip(pf.p_mask.iter().copied());
        let health = &self.health;
        self.pipeline.process_observed(pf.t_s, seen, |why| health.add(why.reason(), 1))
    }

    fn adopt(&mut self, c: &Calibration) {
        self.pipeline.set_model(c.camera_model(&self.cam));
        self.health.add("calibration_updates", 1);
        report_calibration(&self.health, c);
        tracing::info!(
            focal_px = c.focal_px,
            tilt_rad = c.tilt_rad,
            height_m = c.height_m,
            samples = c.samples,
            "Calibration refined"
        );
    }

    fn report_video(&self) {
        let ord = Ordering::Relaxed;
        self.health.set("video_frames", self.video.frames.load(ord));
        self.health.set("video_lost", self.video.lost.load(ord));
        self.health.set("video_reopened", self.video.reopened.load(ord));
        self.health.set("frames_skipped", self.skipped.load(ord));
    }
}

/// How sure the calibration in use is, in health.
fn report_calibration(health: &Health, c: &Calibration) {
    health.set("calibration_samples", c.samples as u64);
    health.set("calibration_residual_cpx", (c.residual * 100.0).round() as u64);
}
