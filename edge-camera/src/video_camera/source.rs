//! The video camera's frames: read from its input (ffmpeg, `crate::video`) and stamped in
//! stream time, anchored at each opening's first frame to the wall clock (a live stream)
//! or to the simulation clock (a file, played at the simulation's pace).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use node::SimClock;

use crate::video::{Frame, VideoError, VideoInput, VideoOptions, VideoReader, VideoStats};

/// A frame more than this behind its stamp is not worth pose, nanoseconds.
const STALE_NS: u64 = 1_000_000_000;

/// One frame read, with its stamp.
pub(super) struct Stamped {
    pub frame: Frame,
    pub stamp_ns: u64,
    /// When it was read: the latency in health runs from here to its publishing.
    pub read_at: Instant,
    /// It came more than a second after its stamp: a camera that cannot keep up drops
    /// frames (counted) rather than falling ever further behind.
    pub stale: bool,
}

/// Reads and stamps the frames of one input.
pub(super) struct FrameSource {
    reader: VideoReader,
    is_stream: bool,
    clock: SimClock,
    /// The opening the anchor belongs to, and the anchor: (stamp, stream time) of its
    /// first frame.
    opening: u64,
    anchor: (u64, f64),
}

impl FrameSource {
    /// Frames of `input` scaled to `size`; a file is played at its own rate times the
    /// simulation's and looped, as a live camera would deliver it.
    pub fn new(input: VideoInput, size: (u32, u32), clock: SimClock) -> FrameSource {
        let is_stream = input.is_stream();
        let opts = VideoOptions {
            size: Some(size),
            realtime: !is_stream,
            // A file plays at the simulation's pace, so its stamps keep up with the other sources'.
            rate: if is_stream { 1.0 } else { clock.time_scale },
            loop_file: !is_stream,
            ..VideoOptions::default()
        };
        FrameSource { reader: VideoReader::new(input, opts), is_stream, clock, opening: 0, anchor: (0, 0.0) }
    }

    pub fn stats(&self) -> Arc<VideoStats> {
        self.reader.stats()
    }

    /// Setting it ends `next_frame` (with `Ok(None)`) at its next wait.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.reader.stop_flag()
    }

    /// The next frame; `Ok(None)` when stopped (or at the end of a stream that ends).
    pub fn next_frame(&mut self) -> Result<Option<Stamped>, VideoError> {
        let Some(frame) = self.reader.next_frame()? else { return Ok(None) };
        let read_at = Instant::now();
        if frame.opening != self.opening {
            (self.opening, self.anchor) = (frame.opening, (self.now_ns(), frame.pts_s));
        }
        let stamp_ns = self.anchor.0 + ((frame.pts_s - self.anchor.1).max(0.0) * 1e9) as u64;
        let stale = self.now_ns() > stamp_ns + STALE_NS;
        Ok(Some(Stamped { frame, stamp_ns, read_at, stale }))
    }

    fn now_ns(&self) -> u64 {
        if self.is_stream {
            node::now_ns()
        } else {
            self.clock.stamp_ns(self.clock.sim_now_s())
        }
    }
}
