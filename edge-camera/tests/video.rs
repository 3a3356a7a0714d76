//! Video in through a real ffmpeg: a file, an image folder, and an RTSP stream on loopback
//! that is cut and pushed again (the reader must count the loss and reconnect).

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use edge_camera::video::{VideoInput, VideoOptions, VideoReader};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("proxemap-video-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

fn ffmpeg(args: &[&str]) {
    let st = Command::new("ffmpeg").args(["-nostdin", "-v", "error", "-y"]).args(args).status().expect("ffmpeg runs");
    assert!(st.success(), "ffmpeg {args:?}");
}

/// A 2 s, 10 fps synthetic clip (moving test pattern) at 160x120.
fn clip(dir: &Path) -> PathBuf {
    let p = dir.join("clip.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc=size=160x120:rate=10",
        "-t",
        "2",
        "-pix_fmt",
        "yuv420p",
        p.to_str().expect("utf8"),
    ]);
    p
}

#[test]
fn a_file_gives_every_frame_with_stream_timestamps() {
    let dir = scratch("file");
    let mut r = VideoReader::new(VideoInput::parse(clip(&dir).to_str().expect("utf8")), VideoOptions::default());
    let mut pts = Vec::new();
    while let Some(f) = r.next_frame().expect("decodes") {
        assert_eq!((f.width, f.height, f.rgb.len()), (160, 120, 160 * 120 * 3));
        pts.push(f.pts_s);
    }
    assert_eq!(pts.len(), 20);
    for (i, t) in pts.iter().enumerate() {
        assert!((t - i as f64 * 0.1).abs() < 1e-3, "frame {i} at {t}");
    }
    // Scaled on the way out.
    let opts = VideoOptions { size: Some((64, 48)), ..VideoOptions::default() };
    let mut r = VideoReader::new(VideoInput::parse(clip(&dir).to_str().expect("utf8")), opts);
    let f = r.next_frame().expect("decodes").expect("a frame");
    assert_eq!((f.width, f.height, f.rgb.len()), (64, 48, 64 * 48 * 3));
}

#[test]
fn a_broken_file_is_an_error_not_a_panic() {
    let dir = scratch("broken");
    let p = dir.join("junk.mp4");
    std::fs::write(&p, b"not a video at all").expect("write");
    let mut r = VideoReader::new(VideoInput::File(p), VideoOptions::default());
    let e = r.next_frame().expect_err("must fail");
    assert!(e.to_string().contains("could not decode"), "{e}");
}

#[test]
fn an_image_folder_plays_in_name_order_at_its_rate() {
    let dir = scratch("folder");
    let c = clip(&dir);
    let imgs = dir.join("imgs");
    std::fs::create_dir_all(&imgs).expect("dir");
    ffmpeg(&["-i", c.to_str().expect("utf8"), "-frames:v", "5", imgs.join("f%03d.png").to_str().expect("utf8")]);
    let opts = VideoOptions { folder_fps: 5.0, ..VideoOptions::default() };
    let mut r = VideoReader::new(VideoInput::parse(imgs.to_str().expect("utf8")), opts);
    let mut pts = Vec::new();
    while let Some(f) = r.next_frame().expect("decodes") {
        assert_eq!((f.width, f.height), (160, 120));
        pts.push(f.pts_s);
    }
    assert_eq!(pts, vec![0.0, 0.2, 0.4, 0.6, 0.8]);
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// An encoder pushing a clip in real time to `url`, as a camera would.
fn push(clip: &Path, url: &str) -> Kill {
    Kill(
        Command::new("ffmpeg")
            .args(["-nostdin", "-v", "error", "-re", "-stream_loop", "-1", "-i"])
            .arg(clip)
            .args(["-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-f", "rtsp"])
            .args(["-rtsp_transport", "tcp", url])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("ffmpeg pusher"),
    )
}

/// Keeps an encoder pushing (restarting it while the listener is not up yet) until stopped.
struct Pusher {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Pusher {
    fn start(clip: &Path, url: &str) -> Pusher {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (s, clip, url) = (stop.clone(), clip.to_path_buf(), url.to_string());
        let thread = std::thread::spawn(move || {
            while !s.load(std::sync::atomic::Ordering::Relaxed) {
                let mut p = push(&clip, &url);
                while !s.load(std::sync::atomic::Ordering::Relaxed) && p.0.try_wait().ok().flatten().is_none() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        Pusher { stop, thread: Some(thread) }
    }

    fn stop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn an_rtsp_stream_that_drops_is_counted_and_reopened() {
    let dir = scratch("rtsp");
    let c = clip(&dir);
    let url = format!("rtsp://127.0.0.1:{}/cam", free_port());
    let opts = VideoOptions {
        stall: Duration::from_secs(3),
        backoff_min: Duration::from_millis(100),
        backoff_max: Duration::from_millis(400),
        ..VideoOptions::default()
    };
    let mut r = VideoReader::new(VideoInput::Rtsp { url: url.clone(), listen: true }, opts);
    let stats = r.stats();
    // The reader listens; the pusher retries until the listener is up.
    let reader = std::thread::spawn(move || {
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(90);
        while got.len() < 30 && Instant::now() < deadline {
            match r.next_frame() {
                Ok(Some(f)) => got.push((f.opening, f.pts_s, f.width, f.height)),
                Ok(None) => break,
                Err(e) => panic!("stream reader failed: {e}"),
            }
        }
        got
    });
    let frames = |s: &edge_camera::video::VideoStats| s.frames.load(std::sync::atomic::Ordering::Relaxed);
    let lost = |s: &edge_camera::video::VideoStats| s.lost.load(std::sync::atomic::Ordering::Relaxed);
    let mut pusher = Pusher::start(&c, &url);
    let t0 = Instant::now();
    while frames(&stats) < 10 && t0.elapsed() < Duration::from_secs(40) {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(frames(&stats) >= 10, "no frames over RTSP (lost {})", lost(&stats));
    // The camera goes away mid-stream...
    pusher.stop();
    let t1 = Instant::now();
    while lost(&stats) == 0 && t1.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(lost(&stats) >= 1, "loss not counted");
    // ...and comes back.
    pusher = Pusher::start(&c, &url);
    let got = reader.join().expect("reader thread");
    pusher.stop();
    assert_eq!(got.len(), 30, "stream did not resume: {} frames", got.len());
    assert!(got.iter().all(|g| (g.2, g.3) == (160, 120)));
    let (first, last) = (got[0].0, got[got.len() - 1].0);
    assert!(last > first, "frames after the drop must come from a reopened stream");
    assert!(stats.reopened.load(std::sync::atomic::Ordering::Relaxed) >= 1);
    // Stream time, not loop time: within one opening, stamps step by the clip's 0.1 s.
    let same: Vec<f64> = got.iter().filter(|g| g.0 == last).map(|g| g.1).collect();
    for w in same.windows(2) {
        assert!(w[1] >= w[0] && w[1] - w[0] < 0.25, "{same:?}");
    }
    let span = same[same.len() - 1] - same[0];
    assert!(same.len() < 4 || span >= 0.1 * (same.len() - 3) as f64, "{same:?}");
}
