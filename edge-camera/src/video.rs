//! Video in through the `ffmpeg` program as a child process: files, image folders and RTSP
//! streams decoded to raw RGB frames on its stdout. Each frame's timestamp is the stream's
//! own presentation time, read from ffmpeg's `showinfo` filter on its stderr (one line per
//! frame, written before the frame's bytes). A stream that ends or stalls is reopened with
//! backoff; every loss is counted, nothing panics.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum VideoInput {
    File(PathBuf),
    /// A folder of images (the most common image extension in it), in name order.
    Folder(PathBuf),
    /// An RTSP stream. `listen`: ffmpeg waits for a camera or encoder to push to the URL
    /// (`-rtsp_flags listen`) instead of pulling from a server.
    Rtsp {
        url: String,
        listen: bool,
    },
}

impl VideoInput {
    /// `rtsp://..` pulls, `rtsp-listen://..` listens for a push, a directory is an image
    /// folder, anything else a file.
    pub fn parse(s: &str) -> VideoInput {
        if let Some(rest) = s.strip_prefix("rtsp-listen://") {
            VideoInput::Rtsp { url: format!("rtsp://{rest}"), listen: true }
        } else if s.starts_with("rtsp://") || s.starts_with("rtsps://") {
            VideoInput::Rtsp { url: s.to_string(), listen: false }
        } else if Path::new(s).is_dir() {
            VideoInput::Folder(PathBuf::from(s))
        } else {
            VideoInput::File(PathBuf::from(s))
        }
    }

    pub fn is_stream(&self) -> bool {
        matches!(self, VideoInput::Rtsp { .. })
    }
}

#[derive(Debug, Clone)]
pub struct VideoOptions {
    /// Scale every frame to this (width, height); `None` keeps the source's size.
    pub size: Option<(u32, u32)>,
    /// Frame rate of an image folder.
    pub folder_fps: f64,
    /// Read a file at its own pace (ffmpeg `-re`), as a live camera would deliver it.
    pub realtime: bool,
    /// With `realtime`: this many times its own pace (ffmpeg `-readrate`), for a simulation
    /// run faster than the wall clock.
    pub rate: f64,
    /// Start a file again from the beginning when it ends (a file used as a live camera).
    pub loop_file: bool,
    /// No frame for this long means the stream has stalled: it is reopened.
    pub stall: Duration,
    pub backoff_min: Duration,
    pub backoff_max: Duration,
}

impl Default for VideoOptions {
    fn default() -> VideoOptions {
        VideoOptions {
            size: None,
            folder_fps: 10.0,
            realtime: false,
            rate: 1.0,
            loop_file: false,
            stall: Duration::from_secs(10),
            backoff_min: Duration::from_millis(250),
            backoff_max: Duration::from_secs(4),
        }
    }
}

/// One decoded frame, RGB24, row-major.
#[derive(Debug, Clone)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// Presentation time in the stream, seconds (restarts at each reopen of a stream).
    pub pts_s: f64,
    /// How many times the source had been (re)opened when this frame came: frames of one
    /// opening share a time base.
    pub opening: u64,
}

/// Counters a camera copies into its health.
#[derive(Debug, Default)]
pub struct VideoStats {
    pub frames: AtomicU64,
    /// Streams that ended, stalled or failed to open (each is followed by a reopen).
    pub lost: AtomicU64,
    pub reopened: AtomicU64,
}

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("cannot start ffmpeg: {0}")]
    Spawn(std::io::Error),
    #[error("no images in folder {0}")]
    EmptyFolder(PathBuf),
    #[error("ffmpeg could not decode {input}: {detail}")]
    Decode { input: String, detail: String },
}

/// Reads frames from one input, reopening streams that drop.
pub struct VideoReader {
    input: VideoInput,
    opts: VideoOptions,
    stats: Arc<VideoStats>,
    stop: Arc<AtomicBool>,
    open: Option<Open>,
    openings: u64,
    backoff: Duration,
}

struct Open {
    child: Child,
    stdout: ChildStdout,
    info: Receiver<FrameInfo>,
    tail: Arc<Mutex<VecDeque<String>>>,
    frames: u64,
}

#[derive(Debug, Clone, Copy)]
struct FrameInfo {
    pts_s: f64,
    width: u32,
    height: u32,
}

impl Drop for Open {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl VideoReader {
    pub fn new(input: VideoInput, opts: VideoOptions) -> VideoReader {
        let backoff = opts.backoff_min;
        VideoReader { input, opts, stats: Arc::default(), stop: Arc::default(), open: None, openings: 0, backoff }
    }

    pub fn stats(&self) -> Arc<VideoStats> {
        self.stats.clone()
    }

    /// Setting this flag ends `next_frame` (with `Ok(None)`) at its next wait.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// The next frame; `Ok(None)` at the end of a file (not looped) or when stopped. A
    /// stream never ends: losses are counted and it is reopened with backoff. A file that
    /// ffmpeg cannot decode at all is an error.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, VideoError> {
        loop {
            if self.stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            if self.open.is_none() {
                match self.spawn() {
                    Ok(open) => {
                        if self.openings > 0 {
                            self.stats.reopened.fetch_add(1, Ordering::Relaxed);
                        }
                        self.openings += 1;
                        self.open = Some(open);
                    }
                    Err(e) if self.input.is_stream() => {
                        tracing::warn!(error = %e, "Video source did not open; retrying");
                        self.lost_and_wait();
                        continue;
                    }
                    Err(e) => return Err(e),
                }
            }
            let Some(open) = self.open.as_mut() else { continue };
            // Before an opening's first frame: a listener may wait for its pusher as long as
            // it takes; a puller gets time to connect and probe the stream.
            let stall = match (&self.input, open.frames) {
                (VideoInput::Rtsp { listen: true, .. }, 0) => Duration::MAX,
                (_, 0) => self.opts.stall + Duration::from_secs(10),
                _ => self.opts.stall,
            };
            match read_one(open, stall, &self.stop) {
                Some((info, rgb)) => {
                    open.frames += 1;
                    self.backoff = self.opts.backoff_min;
                    self.stats.frames.fetch_add(1, Ordering::Relaxed);
                    return Ok(Some(Frame {
                        width: info.width,
                        height: info.height,
                        rgb,
                        pts_s: info.pts_s,
                        opening: self.openings,
                    }));
                }
                None => {
                    let detail: String = node::sync::lock(&open.tail).iter().cloned().collect::<Vec<_>>().join(" | ");
                    let got_frames = self.stats.frames.load(Ordering::Relaxed) > 0;
                    self.open = None;
                    if self.stop.load(Ordering::Relaxed) {
                        return Ok(None);
                    }
                    if self.input.is_stream() {
                        tracing::warn!(%detail, "Video stream lost; reopening");
                        self.lost_and_wait();
                    } else if !got_frames {
                        return Err(VideoError::Decode { input: self.describe(), detail });
                    } else if self.opts.loop_file {
                        continue;
                    } else {
                        return Ok(None);
                    }
                }
            }
        }
    }

    fn describe(&self) -> String {
        match &self.input {
            VideoInput::File(p) | VideoInput::Folder(p) => p.display().to_string(),
            VideoInput::Rtsp { url, .. } => url.clone(),
        }
    }

    fn lost_and_wait(&mut self) {
        self.stats.lost.fetch_add(1, Ordering::Relaxed);
        let until = Instant::now() + self.backoff;
        while Instant::now() < until && !self.stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(20));
        }
        self.backoff = (self.backoff * 2).min(self.opts.backoff_max);
    }

    fn spawn(&self) -> Result<Open, VideoError> {
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-nostdin", "-hide_banner", "-nostats", "-loglevel", "info"]);
        match &self.input {
            VideoInput::File(p) => {
                if self.opts.realtime {
                    let rate = if self.opts.rate.is_finite() && self.opts.rate > 0.0 { self.opts.rate } else { 1.0 };
                    cmd.args(["-readrate", &format!("{rate}")]);
                }
                cmd.arg("-i").arg(p);
            }
            VideoInput::Folder(dir) => {
                let ext = image_extension(dir).ok_or_else(|| VideoError::EmptyFolder(dir.clone()))?;
                cmd.args(["-framerate", &format!("{}", self.opts.folder_fps), "-pattern_type", "glob", "-i"]);
                cmd.arg(dir.join(format!("*.{ext}")));
            }
            VideoInput::Rtsp { url, listen } => {
                // Probe briefly: the default (5 s) would hold the first frame back.
                cmd.args(["-rtsp_transport", "tcp", "-probesize", "500000", "-analyzeduration", "1000000"]);
                if *listen {
                    cmd.args(["-rtsp_flags", "listen", "-timeout", "-1"]);
                } else {
                    // Socket I/O timeout in microseconds, so a dead server ends ffmpeg.
                    cmd.args(["-timeout", "5000000"]);
                }
                cmd.args(["-i", url]);
            }
        }
        let mut filters = Vec::new();
        if let Some((w, h)) = self.opts.size {
            filters.push(format!("scale={w}:{h}"));
        }
        filters.push("format=rgb24".into());
        filters.push("showinfo".into());
        cmd.args([
            "-an",
            "-vf",
            &filters.join(","),
            "-fps_mode",
            "passthrough",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ]);
        cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(VideoError::Spawn)?;
        let (Some(stdout), Some(stderr)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            return Err(VideoError::Spawn(std::io::Error::other("no pipes")));
        };
        let (tx, info) = mpsc::sync_channel(256);
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail_w = tail.clone();
        let size = self.opts.size;
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                // Only frames of the size asked for (ffmpeg scales every frame to it): a
                // file's metadata printed on the same stream could otherwise pose as one.
                let frame = parse_showinfo(&line).filter(|i| match size {
                    Some(wh) => (i.width, i.height) == wh,
                    None => i.width.max(i.height) <= MAX_SIDE_PX,
                });
                if let Some(i) = frame {
                    if tx.send(i).is_err() {
                        break;
                    }
                } else {
                    let mut t = node::sync::lock(&tail_w);
                    t.push_back(line);
                    if t.len() > 4 {
                        t.pop_front();
                    }
                }
            }
        });
        Ok(Open { child, stdout, info, tail, frames: 0 })
    }
}

/// The longest side of a frame taken at its own size, pixels.
const MAX_SIDE_PX: u32 = 8192;

/// The next frame of an open ffmpeg: its showinfo line, then its bytes. `None` when the
/// stream ended, stalled or was stopped.
fn read_one(open: &mut Open, stall: Duration, stop: &AtomicBool) -> Option<(FrameInfo, Vec<u8>)> {
    let started = Instant::now();
    let info = loop {
        match open.info.recv_timeout(Duration::from_millis(100)) {
            Ok(i) => break i,
            Err(RecvTimeoutError::Disconnected) => return None,
            Err(RecvTimeoutError::Timeout) => {
                if stop.load(Ordering::Relaxed) || started.elapsed() > stall {
                    return None;
                }
            }
        }
    };
    let n = info.width as usize * info.height as usize * 3;
    if n == 0 {
        return None;
    }
    let mut rgb = vec![0u8; n];
    open.stdout.read_exact(&mut rgb).ok()?;
    Some((info, rgb))
}

/// `pts_time:` and `s:WxH` from one `showinfo` line.
fn parse_showinfo(line: &str) -> Option<FrameInfo> {
    if !line.starts_with("[Parsed_showinfo") || !line.contains(" n:") {
        return None;
    }
    let field = |key: &str| -> Option<&str> {
        let at = line.find(key)? + key.len();
        line[at..].split_whitespace().next()
    };
    let pts_s: f64 = field("pts_time:")?.parse().ok()?;
    let (w, h) = field(" s:")?.split_once('x')?;
    Some(FrameInfo { pts_s, width: w.parse().ok()?, height: h.parse().ok()? })
}

fn image_extension(dir: &Path) -> Option<String> {
    let mut counts: Vec<(String, usize)> = Vec::new();
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        let Some(ext) = p.extension().and_then(|x| x.to_str()) else { continue };
        let ext = ext.to_string();
        if !["png", "jpg", "jpeg", "bmp", "ppm", "tif", "tiff"].contains(&ext.to_ascii_lowercase().as_str()) {
            continue;
        }
        match counts.iter_mut().find(|(x, _)| *x == ext) {
            Some(c) => c.1 += 1,
            None => counts.push((ext, 1)),
        }
    }
    counts.into_iter().max_by_key(|c| c.1).map(|c| c.0)
}

/// Reads frames on a thread and hands them over a bounded channel of `depth`; when the
/// consumer is slower the oldest waiting frame is not kept (counted in `dropped`).
pub struct FrameFeed {
    pub frames: tokio::sync::mpsc::Receiver<Result<Frame, String>>,
    pub stats: Arc<VideoStats>,
    pub dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
}

impl FrameFeed {
    pub fn start(mut reader: VideoReader, depth: usize) -> FrameFeed {
        let (tx, frames) = tokio::sync::mpsc::channel(depth.max(1));
        let stats = reader.stats();
        let stop = reader.stop_flag();
        let dropped = Arc::new(AtomicU64::new(0));
        let dropped_w = dropped.clone();
        std::thread::spawn(move || loop {
            match reader.next_frame() {
                Ok(Some(f)) => match tx.try_send(Ok(f)) {
                    Ok(()) => {}
                    Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => {
                        dropped_w.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => break,
                },
                Ok(None) => break,
                Err(e) => {
                    let _ = tx.blocking_send(Err(e.to_string()));
                    break;
                }
            }
        });
        FrameFeed { frames, stats, dropped, stop }
    }
}

impl Drop for FrameFeed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines_give_time_and_size() {
        let l = "[Parsed_showinfo_1 @ 0x5655] n:   2 pts:   2048 pts_time:0.2     pos:     4584 fmt:rgb24 sar:1/1 s:320x240 i:P iskey:0";
        let i = parse_showinfo(l).expect("parsed");
        assert_eq!((i.pts_s, i.width, i.height), (0.2, 320, 240));
        assert!(parse_showinfo("[rtsp @ 0x1] method SETUP failed").is_none());
        // A file's metadata echoed on the same stream is no frame.
        assert!(
            parse_showinfo("    comment         : [Parsed_showinfo] n:0 pts_time:0 s:600000000x600000000").is_none()
        );
    }

    #[test]
    fn inputs_are_told_apart() {
        assert_eq!(
            VideoInput::parse("rtsp-listen://127.0.0.1:9/cam"),
            VideoInput::Rtsp { url: "rtsp://127.0.0.1:9/cam".into(), listen: true }
        );
        assert_eq!(VideoInput::parse("rtsp://h/cam"), VideoInput::Rtsp { url: "rtsp://h/cam".into(), listen: false });
        assert_eq!(VideoInput::parse("/no/such/clip.avi"), VideoInput::File("/no/such/clip.avi".into()));
    }
}
