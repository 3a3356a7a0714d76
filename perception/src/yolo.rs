//! YOLO11n-pose (AGPL-3.0 weights, an opt-in alternative to MoveNet): pre- and
//! post-processing around the ONNX export that `deploy/setup-models --yolo` makes. Input
//! `images` float32 [1,3,S,S], RGB/255, the frame letterboxed into S x S with grey 114;
//! output `output0` [1,56,N]: per anchor cx, cy, w, h (input pixels), person score, then
//! 17 x (x, y, visibility), sigmoids already applied. Decoded as ultralytics does: score above
//! a threshold, NMS at IoU 0.7, at most 300 people, letterbox undone to frame pixels.

use crate::pose::{iou, resize, Detected};

/// ultralytics' default confidence threshold.
pub const MIN_SCORE: f32 = 0.25;
/// ultralytics' default NMS IoU.
pub const NMS_IOU: f32 = 0.7;
const MAX_DET: usize = 300;
/// Values per anchor: box (4), score (1), 17 keypoints x 3.
pub const CHANNELS: usize = 56;
const PAD: f32 = 114.0;

/// How a frame was put into the square input: input = frame * scale + (left, top).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    pub scale: f32,
    pub left: f32,
    pub top: f32,
    /// The frame's size, to clip mapped-back points to.
    pub w: f32,
    pub h: f32,
}

impl Letterbox {
    /// ultralytics' LetterBox (auto=False, center=True): scale to fit, pad evenly.
    pub fn new(w: u32, h: u32, size: u32) -> Letterbox {
        let (fw, fh, s) = (w as f32, h as f32, size as f32);
        let scale = (s / fw).min(s / fh);
        let (uw, uh) = ((fw * scale).round(), (fh * scale).round());
        let left = ((s - uw) / 2.0 - 0.1).round();
        let top = ((s - uh) / 2.0 - 0.1).round();
        Letterbox { scale, left, top, w: fw, h: fh }
    }

    /// The size the frame is resized to inside the square.
    fn inner(&self) -> (u32, u32) {
        ((self.w * self.scale).round() as u32, (self.h * self.scale).round() as u32)
    }

    /// An input-pixel point back in frame pixels, clipped to the frame.
    pub fn undo(&self, x: f32, y: f32) -> (f32, f32) {
        (((x - self.left) / self.scale).clamp(0.0, self.w), ((y - self.top) / self.scale).clamp(0.0, self.h))
    }
}

/// The model input for an RGB frame: CHW float32 RGB/255 of the letterboxed frame.
pub fn preprocess(rgb: &[u8], w: u32, h: u32, size: u32) -> (Vec<f32>, Letterbox) {
    let lb = Letterbox::new(w, h, size);
    let (iw, ih) = lb.inner();
    let small = resize(rgb, w, h, [0.0, 0.0, w as f32, h as f32], iw, ih);
    let s = size as usize;
    let (left, top) = (lb.left as usize, lb.top as usize);
    let mut out = vec![PAD / 255.0; 3 * s * s];
    for y in 0..ih as usize {
        for x in 0..iw as usize {
            let (oy, ox) = (y + top, x + left);
            if oy >= s || ox >= s {
                continue;
            }
            for ch in 0..3 {
                out[ch * s * s + oy * s + ox] = f32::from(small[(y * iw as usize + x) * 3 + ch]) / 255.0;
            }
        }
    }
    (out, lb)
}

/// The model's [56, N] output (channel-major, as ONNX lays out [1,56,N]) to people in frame
/// pixels, best first, after NMS.
pub fn decode(out: &[f32], lb: &Letterbox, min_score: f32) -> Vec<Detected> {
    let n = out.len() / CHANNELS;
    let at = |c: usize, i: usize| out[c * n + i];
    let mut found = Vec::new();
    for i in 0..n {
        let score = at(4, i);
        if score.is_nan() || score <= min_score {
            continue;
        }
        let (cx, cy, bw, bh) = (at(0, i), at(1, i), at(2, i), at(3, i));
        if ![cx, cy, bw, bh].iter().all(|v| v.is_finite()) {
            continue;
        }
        let (x0, y0) = lb.undo(cx - bw / 2.0, cy - bh / 2.0);
        let (x1, y1) = lb.undo(cx + bw / 2.0, cy + bh / 2.0);
        let mut keypoints = [[0.0f32; 3]; 17];
        for (j, k) in keypoints.iter_mut().enumerate() {
            let (x, y) = lb.undo(at(5 + 3 * j, i), at(6 + 3 * j, i));
            let v = at(7 + 3 * j, i);
            *k = [x, y, if v.is_finite() { v } else { 0.0 }];
        }
        found.push(Detected { score, bbox: [x0, y0, x1, y1], keypoints });
    }
    nms(found, NMS_IOU)
}

/// Greedy non-maximum suppression: best first, a box overlapping a kept one by more than
/// `thresh` IoU is dropped; at most 300 kept.
pub fn nms(mut found: Vec<Detected>, thresh: f32) -> Vec<Detected> {
    found.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Detected> = Vec::new();
    for d in found {
        if kept.len() == MAX_DET {
            break;
        }
        if kept.iter().all(|k| iou(&k.bbox, &d.bbox) <= thresh) {
            kept.push(d);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_of_a_4_3_frame_pads_top_and_bottom_and_undoes_exactly() {
        let lb = Letterbox::new(768, 576, 640);
        assert!((lb.scale - 640.0 / 768.0).abs() < 1e-6);
        assert_eq!((lb.left, lb.top), (0.0, 80.0));
        assert_eq!(lb.inner(), (640, 480));
        // A frame point through the letterbox and back.
        let (fx, fy) = (300.0f32, 200.0f32);
        let (ix, iy) = (fx * lb.scale + lb.left, fy * lb.scale + lb.top);
        let (bx, by) = lb.undo(ix, iy);
        assert!((bx - fx).abs() < 1e-3 && (by - fy).abs() < 1e-3, "{bx},{by}");
        // Points in the padding clip to the frame's edge.
        assert_eq!(lb.undo(10.0, 5.0), (12.0, 0.0));
        let tall = Letterbox::new(480, 640, 640);
        assert_eq!((tall.left, tall.top), (80.0, 0.0));
    }

    #[test]
    fn preprocess_puts_the_frame_between_grey_bars() {
        let (w, h) = (64u32, 32u32);
        let rgb: Vec<u8> = (0..w * h).flat_map(|_| [255u8, 0, 10]).collect();
        let (x, lb) = preprocess(&rgb, w, h, 64);
        assert_eq!((lb.left, lb.top), (0.0, 16.0));
        let s = 64usize;
        let px = |ch: usize, y: usize, xx: usize| x[ch * s * s + y * s + xx];
        assert!((px(0, 0, 0) - 114.0 / 255.0).abs() < 1e-6, "pad row");
        assert!((px(0, 63, 5) - 114.0 / 255.0).abs() < 1e-6, "pad row");
        assert!((px(0, 16, 0) - 1.0).abs() < 1e-6 && px(1, 30, 40) == 0.0, "frame is RGB/255");
        assert!((px(2, 47, 63) - 10.0 / 255.0).abs() < 1e-6);
    }

    fn person(score: f32, b: [f32; 4]) -> Detected {
        Detected { score, bbox: b, keypoints: [[0.0; 3]; 17] }
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes_and_separate_people() {
        let kept = nms(
            vec![
                person(0.6, [0.0, 0.0, 10.0, 20.0]),
                person(0.9, [1.0, 0.0, 11.0, 20.0]), // IoU 0.82 with the first
                person(0.5, [0.0, 0.0, 10.0, 12.0]), // IoU 0.6 with the first: kept at 0.7
                person(0.7, [40.0, 0.0, 50.0, 20.0]),
            ],
            0.7,
        );
        assert_eq!(kept.iter().map(|d| d.score).collect::<Vec<_>>(), vec![0.9, 0.7, 0.5]);
    }

    #[test]
    fn decode_reads_channel_major_output_and_maps_to_frame_pixels() {
        // A 768x576 frame in 640: scale 5/6, top pad 80. Four anchors.
        let lb = Letterbox::new(768, 576, 640);
        let n = 4;
        let mut out = vec![0.0f32; CHANNELS * n];
        let mut set = |c: usize, i: usize, v: f32| out[c * n + i] = v;
        // Anchor 1: a person whose box in frame pixels is (120, 120)-(240, 360).
        let s = 5.0 / 6.0;
        set(0, 1, 180.0 * s);
        set(1, 1, 240.0 * s + 80.0);
        set(2, 1, 120.0 * s);
        set(3, 1, 240.0 * s);
        set(4, 1, 0.8);
        // Its nose at frame (150, 130), visibility 0.9; its right ankle (16) at (200, 350).
        set(5, 1, 150.0 * s);
        set(6, 1, 130.0 * s + 80.0);
        set(7, 1, 0.9);
        set(5 + 48, 1, 200.0 * s);
        set(6 + 48, 1, 350.0 * s + 80.0);
        set(7 + 48, 1, 0.4);
        // Anchor 2: the same person, worse scored: NMS removes it.
        for c in 0..4 {
            let v = out[c * n + 1] + 1.0;
            out[c * n + 2] = v;
        }
        out[4 * n + 2] = 0.6;
        // Anchor 3: someone under the threshold; anchor 0: nothing.
        out[4 * n + 3] = 0.2;
        out[2 * n + 3] = 50.0;
        out[3 * n + 3] = 50.0;
        let d = decode(&out, &lb, MIN_SCORE);
        assert_eq!(d.len(), 1, "{d:?}");
        let close = |a: f32, b: f32| (a - b).abs() < 1e-3;
        assert_eq!(d[0].score, 0.8);
        let b = d[0].bbox;
        assert!(close(b[0], 120.0) && close(b[1], 120.0) && close(b[2], 240.0) && close(b[3], 360.0), "{b:?}");
        let k = d[0].keypoints;
        assert!(close(k[0][0], 150.0) && close(k[0][1], 130.0) && k[0][2] == 0.9, "{:?}", k[0]);
        assert!(close(k[16][0], 200.0) && close(k[16][1], 350.0) && k[16][2] == 0.4, "{:?}", k[16]);
    }
}
