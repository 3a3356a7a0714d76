//! Multi-person 17-keypoint pose with MoveNet MultiPose Lightning (ONNX, Apache-2.0 weights)
//! through `ort` and ONNX Runtime loaded at run time. The model sees at most six people per
//! inference and misses small ones at its native 256 px, so a frame is run whole at a
//! chosen input size and, optionally, again as a grid of overlapping tiles; detections from
//! all runs are mapped back to frame pixels and duplicates merged by box overlap.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::Tensor;

/// People scored at or below this are not people (MODELS.md: about 0.2).
pub const PERSON_MIN_SCORE: f32 = 0.2;
/// Values per person slot in MoveNet's output: 17 x (y, x, score), then a box and a score.
const SLOT: usize = 56;
const SLOTS: usize = 6;

/// One person found in a frame, in that frame's pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Detected {
    pub score: f32,
    /// (x0, y0, x1, y1), pixels.
    pub bbox: [f32; 4],
    /// (x, y, score) per COCO keypoint, pixels.
    pub keypoints: [[f32; 3]; 17],
}

#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error("no pose model: set PROXEMAP_POSE_MODEL or run deploy/setup-models (looked for {0})")]
    NoModel(PathBuf),
    #[error("no ONNX Runtime: set ORT_DYLIB_PATH or run deploy/setup-models (looked for {0})")]
    NoRuntime(PathBuf),
    #[error("ONNX Runtime: {0}")]
    Ort(String),
    #[error("model output has {0} values, expected {expected}", expected = SLOTS * SLOT)]
    Output(usize),
    #[error("YOLO pose output has shape {0:?}, expected [1,56,N]")]
    YoloOutput(Vec<i64>),
    #[error("frame of {0} bytes is not {1}x{2} RGB")]
    Frame(usize, u32, u32),
}

pub fn ort_err(e: impl std::fmt::Display) -> PoseError {
    PoseError::Ort(e.to_string())
}

/// How a frame is cut into model inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseConfig {
    /// Whole-frame input width in pixels (a multiple of 32); the height keeps the frame's
    /// aspect, rounded to a multiple of 32. 0 skips the whole-frame run.
    pub input_w: u32,
    /// Tiles across and down (0 or 1x1 = no tiling); each tile is `tile_w` wide at the input.
    pub tiles: (u32, u32),
    pub tile_w: u32,
    /// Fraction of a tile shared with its neighbour, so someone on a seam is whole in one.
    pub overlap: f32,
    pub min_score: f32,
}

impl Default for PoseConfig {
    fn default() -> PoseConfig {
        PoseConfig { input_w: 256, tiles: (2, 1), tile_w: 256, overlap: 0.2, min_score: PERSON_MIN_SCORE }
    }
}

impl PoseConfig {
    /// Parses `full=W,tiles=CxR,tile=W` (any subset), as the `--pose` flag gives it.
    pub fn parse(s: &str) -> Result<PoseConfig, String> {
        let mut c = PoseConfig { tiles: (0, 0), ..PoseConfig::default() };
        for part in s.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| format!("`{part}`: expected key=value"))?;
            let num = |v: &str| v.parse::<u32>().map_err(|e| format!("`{part}`: {e}"));
            match k {
                "full" => c.input_w = num(v)?,
                "tile" => c.tile_w = num(v)?,
                "tiles" => {
                    let (a, b) = v.split_once('x').ok_or_else(|| format!("`{part}`: expected CxR"))?;
                    c.tiles = (num(a)?, num(b)?);
                }
                "score" => c.min_score = v.parse().map_err(|e| format!("`{part}`: {e}"))?,
                _ => return Err(format!("`{k}`: unknown (full, tiles, tile, score)")),
            }
        }
        if !c.input_w.is_multiple_of(32) || !c.tile_w.is_multiple_of(32) {
            return Err("input widths must be multiples of 32".into());
        }
        Ok(c)
    }
}

/// setup-models' cache directory.
pub fn model_cache() -> PathBuf {
    std::env::var_os("PROXEMAP_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/proxemap")))
        .unwrap_or_else(|| PathBuf::from(".cache/proxemap"))
        .join("models")
}

/// Where setup-models puts things, unless the environment says otherwise.
pub fn default_paths() -> (PathBuf, PathBuf) {
    let cache = model_cache();
    let model = std::env::var_os("PROXEMAP_POSE_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| cache.join("movenet-multipose-lightning.onnx"));
    let lib = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| cache.join("onnxruntime/libonnxruntime.so.1.31.1"));
    (model, lib)
}

static ENV: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

pub fn environment(lib: &Path) -> Result<&'static ort::environment::Environment, PoseError> {
    ENV.get_or_init(|| {
        ort::init_from(lib).map_err(|e| e.to_string())?.with_name("proxemap").build().map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| PoseError::Ort(e.clone()))
}

/// An ONNX Runtime session of `model` on `threads` intra-op threads, with the runtime
/// library at `lib` (the pose models and the mask classifier alike).
pub fn open_session(model: &Path, lib: &Path, threads: usize) -> Result<Session, PoseError> {
    if !model.is_file() {
        return Err(PoseError::NoModel(model.to_path_buf()));
    }
    if !lib.is_file() {
        return Err(PoseError::NoRuntime(lib.to_path_buf()));
    }
    let env = environment(lib)?;
    let session = Session::builder(env)
        .map_err(ort_err)?
        .with_intra_threads(threads.max(1))
        .map_err(ort_err)?
        .commit_from_file(model)
        .map_err(ort_err)?;
    Ok(session)
}

/// Which pose model a session holds, told at load by its input: MoveNet's `input` int32
/// [1,H,W,3], or YOLO11n-pose's `images` float32 [1,3,S,S] (see yolo.rs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseKind {
    MoveNet,
    Yolo { size: u32 },
}

pub struct PoseModel {
    session: Session,
    pub kind: PoseKind,
}

impl PoseModel {
    /// Loads the model from the environment's or the cache's paths, on `threads` threads.
    pub fn from_env(threads: usize) -> Result<PoseModel, PoseError> {
        let (model, lib) = default_paths();
        PoseModel::load(&model, &lib, threads)
    }

    pub fn load(model: &Path, lib: &Path, threads: usize) -> Result<PoseModel, PoseError> {
        let session = open_session(model, lib, threads)?;
        let kind = match session.inputs().first() {
            Some(i) if i.name() == "images" => match i.dtype().tensor_shape().map(|s| s.to_vec()).as_deref() {
                Some([1, 3, h, w]) if h == w && *h > 0 => PoseKind::Yolo { size: *h as u32 },
                s => {
                    return Err(PoseError::Ort(format!("YOLO pose input `images` has shape {s:?}, expected [1,3,S,S]")))
                }
            },
            _ => PoseKind::MoveNet,
        };
        Ok(PoseModel { session, kind })
    }

    /// The raw model output for an RGB image already at the input size (`w`, `h`
    /// multiples of 32): six slots of 56 values.
    pub fn infer(&mut self, rgb: &[u8], w: u32, h: u32) -> Result<Vec<f32>, PoseError> {
        if rgb.len() != w as usize * h as usize * 3 {
            return Err(PoseError::Frame(rgb.len(), w, h));
        }
        let data: Vec<i32> = rgb.iter().map(|&b| i32::from(b)).collect();
        let input = Tensor::from_array(([1usize, h as usize, w as usize, 3], data)).map_err(ort_err)?;
        let outputs = self.session.run(ort::inputs!["input" => input]).map_err(ort_err)?;
        let (_, out) = outputs["output_0"].try_extract_tensor::<f32>().map_err(ort_err)?;
        if out.len() != SLOTS * SLOT {
            return Err(PoseError::Output(out.len()));
        }
        Ok(out.to_vec())
    }

    /// Everyone in an RGB frame, in frame pixels, with the whole-frame and tile runs that
    /// `cfg` asks for.
    pub fn detect(&mut self, rgb: &[u8], w: u32, h: u32, cfg: &PoseConfig) -> Result<Vec<Detected>, PoseError> {
        if rgb.len() != w as usize * h as usize * 3 {
            return Err(PoseError::Frame(rgb.len(), w, h));
        }
        if let PoseKind::Yolo { size } = self.kind {
            return self.detect_yolo(rgb, w, h, size, cfg.min_score.max(crate::yolo::MIN_SCORE));
        }
        let mut found = Vec::new();
        for view in views(w, h, cfg) {
            let input = resize(rgb, w, h, view.crop, view.in_w, view.in_h);
            let out = self.infer(&input, view.in_w, view.in_h)?;
            found.extend(decode(&out, view.crop, cfg.min_score));
        }
        Ok(merge(found))
    }

    /// YOLO sees the whole frame once, letterboxed; `cfg`'s sizes and tiles do not apply.
    fn detect_yolo(
        &mut self,
        rgb: &[u8],
        w: u32,
        h: u32,
        size: u32,
        min_score: f32,
    ) -> Result<Vec<Detected>, PoseError> {
        let (data, lb) = crate::yolo::preprocess(rgb, w, h, size);
        let input = Tensor::from_array(([1usize, 3, size as usize, size as usize], data)).map_err(ort_err)?;
        let outputs = self.session.run(ort::inputs!["images" => input]).map_err(ort_err)?;
        let (shape, out) = outputs["output0"].try_extract_tensor::<f32>().map_err(ort_err)?;
        if shape.len() != 3 || shape[0] != 1 || shape[1] != crate::yolo::CHANNELS as i64 {
            return Err(PoseError::YoloOutput(shape.to_vec()));
        }
        Ok(crate::yolo::decode(out, &lb, min_score))
    }
}

/// One model run: a crop of the frame (x0, y0, x1, y1, pixels) at an input size.
#[derive(Debug, Clone, Copy, PartialEq)]
struct View {
    crop: [f32; 4],
    in_w: u32,
    in_h: u32,
}

fn round32(x: f32) -> u32 {
    ((x / 32.0).round().max(1.0) as u32) * 32
}

fn views(w: u32, h: u32, cfg: &PoseConfig) -> Vec<View> {
    let (fw, fh) = (w as f32, h as f32);
    let mut v = Vec::new();
    if cfg.input_w > 0 {
        v.push(View { crop: [0.0, 0.0, fw, fh], in_w: cfg.input_w, in_h: round32(cfg.input_w as f32 * fh / fw) });
    }
    let (cols, rows) = cfg.tiles;
    if cols * rows > 1 && cfg.tile_w > 0 {
        let tw = fw / (cols as f32 - (cols as f32 - 1.0) * cfg.overlap);
        let th = fh / (rows as f32 - (rows as f32 - 1.0) * cfg.overlap);
        let in_h = round32(cfg.tile_w as f32 * th / tw);
        for r in 0..rows {
            for c in 0..cols {
                let x0 = c as f32 * tw * (1.0 - cfg.overlap);
                let y0 = r as f32 * th * (1.0 - cfg.overlap);
                v.push(View { crop: [x0, y0, (x0 + tw).min(fw), (y0 + th).min(fh)], in_w: cfg.tile_w, in_h });
            }
        }
    }
    v
}

/// Bilinear resize of a crop of an RGB frame to (ow, oh).
pub fn resize(rgb: &[u8], w: u32, h: u32, crop: [f32; 4], ow: u32, oh: u32) -> Vec<u8> {
    let (w, h) = (w as usize, h as usize);
    let sx = (crop[2] - crop[0]) / ow as f32;
    let sy = (crop[3] - crop[1]) / oh as f32;
    let mut out = Vec::with_capacity(ow as usize * oh as usize * 3);
    for oy in 0..oh {
        let y = (crop[1] + (oy as f32 + 0.5) * sy - 0.5).clamp(0.0, (h - 1) as f32);
        let (y0, fy) = (y.floor() as usize, y.fract());
        let y1 = (y0 + 1).min(h - 1);
        for ox in 0..ow {
            let x = (crop[0] + (ox as f32 + 0.5) * sx - 0.5).clamp(0.0, (w - 1) as f32);
            let (x0, fx) = (x.floor() as usize, x.fract());
            let x1 = (x0 + 1).min(w - 1);
            for ch in 0..3 {
                let p = |yy: usize, xx: usize| f32::from(rgb[(yy * w + xx) * 3 + ch]);
                let top = p(y0, x0) * (1.0 - fx) + p(y0, x1) * fx;
                let bot = p(y1, x0) * (1.0 - fx) + p(y1, x1) * fx;
                out.push((top * (1.0 - fy) + bot * fy).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    out
}

/// MoveNet's six slots to people in frame pixels: the model's coordinates are 0..1 of the
/// crop it saw, y before x.
fn decode(out: &[f32], crop: [f32; 4], min_score: f32) -> Vec<Detected> {
    let (cw, ch) = (crop[2] - crop[0], crop[3] - crop[1]);
    let to_px = |y: f32, x: f32| (crop[0] + x * cw, crop[1] + y * ch);
    out.chunks_exact(SLOT)
        .filter(|s| s[55] > min_score && s.iter().all(|v| v.is_finite()))
        .map(|s| {
            let mut keypoints = [[0.0f32; 3]; 17];
            for (j, k) in keypoints.iter_mut().enumerate() {
                let (x, y) = to_px(s[3 * j], s[3 * j + 1]);
                *k = [x, y, s[3 * j + 2]];
            }
            let (x0, y0) = to_px(s[51], s[52]);
            let (x1, y1) = to_px(s[53], s[54]);
            Detected { score: s[55], bbox: [x0, y0, x1, y1], keypoints }
        })
        .collect()
}

pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union <= 0.0 {
        0.0
    } else {
        inter / union
    }
}

/// Same person seen by two runs: their boxes overlap this much (IoU), or one box lies
/// mostly inside the other (a person cut by a tile edge).
const SAME_IOU: f32 = 0.4;
const SAME_INSIDE: f32 = 0.8;

fn inside(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let area = (a[2] - a[0]).max(0.0) * (a[3] - a[1]).max(0.0);
    if area <= 0.0 {
        0.0
    } else {
        iw * ih / area
    }
}

/// Best-scored first; a detection the same as one already kept is dropped.
fn merge(mut found: Vec<Detected>) -> Vec<Detected> {
    found.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Detected> = Vec::new();
    for d in found {
        let dup = kept.iter().any(|k| {
            iou(&k.bbox, &d.bbox) > SAME_IOU
                || inside(&d.bbox, &k.bbox) > SAME_INSIDE
                || inside(&k.bbox, &d.bbox) > SAME_INSIDE
        });
        if !dup {
            kept.push(d);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_cover_the_frame_with_overlap() {
        let cfg = PoseConfig { input_w: 256, tiles: (2, 2), tile_w: 256, overlap: 0.2, min_score: 0.2 };
        let v = views(768, 576, &cfg);
        assert_eq!(v.len(), 5);
        assert_eq!(v[0], View { crop: [0.0, 0.0, 768.0, 576.0], in_w: 256, in_h: 192 });
        let right = v[2].crop;
        assert!((right[2] - 768.0).abs() < 1e-3 && right[0] < 384.0, "{right:?}");
        assert!(v[1].crop[2] > v[2].crop[0], "tiles overlap");
    }

    #[test]
    fn decode_maps_crop_coordinates_to_frame_pixels() {
        let mut out = vec![0.0f32; SLOTS * SLOT];
        out[0] = 0.5; // nose y
        out[1] = 0.25; // nose x
        out[2] = 0.9;
        out[51..56].copy_from_slice(&[0.1, 0.2, 0.9, 0.4, 0.6]);
        out[SLOT + 55] = 0.1; // a slot under the score is no one
        let d = decode(&out, [100.0, 0.0, 300.0, 400.0], 0.2);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].keypoints[0], [150.0, 200.0, 0.9]);
        assert_eq!(d[0].bbox, [140.0, 40.0, 180.0, 360.0]);
    }

    #[test]
    fn duplicates_from_overlapping_runs_merge_to_the_best() {
        let p = |s: f32, b: [f32; 4]| Detected { score: s, bbox: b, keypoints: [[0.0; 3]; 17] };
        let m = merge(vec![
            p(0.3, [0.0, 0.0, 10.0, 30.0]),
            p(0.5, [1.0, 0.0, 11.0, 31.0]),
            p(0.4, [0.0, 0.0, 10.0, 18.0]), // the same person cut by a tile edge
            p(0.4, [50.0, 0.0, 60.0, 30.0]),
        ]);
        assert_eq!(m.iter().map(|d| d.score).collect::<Vec<_>>(), vec![0.5, 0.4]);
        assert_eq!(m[1].bbox[0], 50.0);
    }
}
