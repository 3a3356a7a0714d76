//! One grid step packed for the store. The food court's grid is 80,000 cells; 30 days of
//! heat and risk steps every 5 minutes as raw `f32` would be 5.5 GB. Packed:
//! - each cell quantized to 12 bits of the step's own maximum (error at most 1 / 8,190 of
//!   that maximum: a colour map shows 256 levels);
//! - each cell predicted from its left, upper and upper-left neighbours (`left + up -
//!   upleft`, exact on planes, small on the kernels' slopes) and the residual zigzagged
//!   into a LEB128 varint, so a smooth slope takes a byte and the empty floor a zero;
//! - zstd (level 3) over that.
//!
//! Measured (`codec::tests`, synthetic): two blobs on the food court's grid pack to about
//! 6 KB, sixty blobs over the whole floor to about 30 KB.
//!
//! Layout: `seconds: u32 LE`, `width: u32 LE`, `cells: u32 LE`, `max: f32 LE`, then the
//! zstd frame. A step whose cells are all zero packs to its header alone.

const HEADER: usize = 16;
const LEVELS: f32 = 4_095.0;
const ZSTD_LEVEL: i32 = 3;

/// Why a stored step cannot be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CodecError {
    #[error("grid step of {0} bytes is shorter than its {HEADER}-byte header")]
    Short(usize),
    #[error("grid step's maximum {0} is not a finite non-negative number")]
    BadMax(f32),
    #[error("grid step's width {width} does not divide its {cells} cells")]
    BadWidth { width: usize, cells: usize },
    #[error("grid step does not decompress: {0}")]
    Zstd(String),
    #[error("grid step holds {got} cells, its header says {want}")]
    Cells { got: usize, want: usize },
    #[error("grid step's varints are cut short")]
    Truncated,
}

fn predict(q: &[i32], k: usize, width: usize) -> i32 {
    let (i, j) = (k % width, k / width);
    let left = if i > 0 { q[k - 1] } else { 0 };
    let up = if j > 0 { q[k - width] } else { 0 };
    let upleft = if i > 0 && j > 0 { q[k - width - 1] } else { 0 };
    left + up - upleft
}

/// Packs `seconds` summed into `cells`, a row-major grid `width` cells wide (non-finite and
/// negative cells count as 0).
pub fn encode(seconds: u32, width: usize, cells: &[f32]) -> Vec<u8> {
    let width = width.max(1);
    let max = cells.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max);
    let mut out = Vec::with_capacity(HEADER + cells.len() / 8);
    out.extend_from_slice(&seconds.to_le_bytes());
    out.extend_from_slice(&(width as u32).to_le_bytes());
    out.extend_from_slice(&(cells.len() as u32).to_le_bytes());
    out.extend_from_slice(&max.to_le_bytes());
    if max <= 0.0 {
        return out;
    }
    let q: Vec<i32> = cells
        .iter()
        .map(|&v| if v.is_finite() && v > 0.0 { (v / max * LEVELS).round().clamp(0.0, LEVELS) as i32 } else { 0 })
        .collect();
    let mut varints = Vec::with_capacity(cells.len());
    for k in 0..q.len() {
        let d = q[k] - predict(&q, k, width);
        let mut z = ((d << 1) ^ (d >> 31)) as u32;
        while z >= 0x80 {
            varints.push((z as u8) | 0x80);
            z >>= 7;
        }
        varints.push(z as u8);
    }
    // Compressing bytes in memory fails only on allocation, which aborts anyway.
    out.extend_from_slice(&zstd::bulk::compress(&varints, ZSTD_LEVEL).unwrap_or_default());
    out
}

/// Unpacks a step: (seconds, cells).
pub fn decode(bytes: &[u8]) -> Result<(u32, Vec<f32>), CodecError> {
    if bytes.len() < HEADER {
        return Err(CodecError::Short(bytes.len()));
    }
    let word = |k: usize| [bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]];
    let seconds = u32::from_le_bytes(word(0));
    let width = u32::from_le_bytes(word(4)) as usize;
    let n = u32::from_le_bytes(word(8)) as usize;
    let max = f32::from_le_bytes(word(12));
    if !(max.is_finite() && max >= 0.0) {
        return Err(CodecError::BadMax(max));
    }
    if width == 0 || !n.is_multiple_of(width) {
        return Err(CodecError::BadWidth { width, cells: n });
    }
    if max == 0.0 {
        return Ok((seconds, vec![0.0; n]));
    }
    // A varint per cell takes at most 5 bytes: more is not a step of `n` cells.
    let varints = zstd::bulk::decompress(&bytes[HEADER..], n * 5).map_err(|e| CodecError::Zstd(e.to_string()))?;
    let mut q: Vec<i32> = Vec::with_capacity(n);
    let (mut z, mut shift) = (0u32, 0u32);
    for b in varints {
        if shift >= 32 || q.len() == n {
            return Err(CodecError::Cells { got: q.len() + 1, want: n });
        }
        z |= u32::from(b & 0x7f) << shift;
        if b & 0x80 != 0 {
            shift += 7;
            continue;
        }
        let d = ((z >> 1) as i32) ^ -((z & 1) as i32);
        let k = q.len();
        q.push(predict(&q, k, width).wrapping_add(d).clamp(0, LEVELS as i32));
        (z, shift) = (0, 0);
    }
    if shift != 0 {
        return Err(CodecError::Truncated);
    }
    if q.len() != n {
        return Err(CodecError::Cells { got: q.len(), want: n });
    }
    Ok((seconds, q.into_iter().map(|v| v as f32 / LEVELS * max).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_smooth_grid_round_trips_within_the_quantum_and_packs_small() {
        // Two Gaussian blobs on an 80,000-cell floor, most of it empty.
        let (w, h) = (320usize, 250usize);
        let cells: Vec<f32> = (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32, (k / w) as f32);
                let blob = |cx: f32, cy: f32, s: f32| (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp();
                let v = 40.0 * blob(80.0, 60.0, 8.0) + 25.0 * blob(200.0, 180.0, 15.0);
                if v < 1e-3 {
                    0.0
                } else {
                    v
                }
            })
            .collect();
        let packed = encode(300, w, &cells);
        let (seconds, back) = decode(&packed).expect("decodes");
        assert_eq!((seconds, back.len()), (300, cells.len()));
        let worst = cells.iter().zip(&back).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst <= 40.0 / 8_190.0 * 1.001, "worst error {worst}");
        assert!(packed.len() < cells.len() / 10, "{} bytes for {} cells", packed.len(), cells.len());
    }

    #[test]
    fn an_empty_step_is_its_header_and_garbage_is_an_error() {
        let packed = encode(60, 10, &[0.0; 1000]);
        assert_eq!(packed.len(), HEADER);
        assert_eq!(decode(&packed), Ok((60, vec![0.0; 1000])));
        assert_eq!(decode(&packed[..5]), Err(CodecError::Short(5)));
        let mut bad = encode(1, 3, &[1.0, 2.0, 3.0]);
        bad[8] = 9; // says 9 cells, holds 3
        assert_eq!(decode(&bad), Err(CodecError::Cells { got: 3, want: 9 }));
        let mut bad = encode(1, 3, &[1.0, 2.0, 3.0]);
        bad[4] = 2; // 2 does not divide 3
        assert_eq!(decode(&bad), Err(CodecError::BadWidth { width: 2, cells: 3 }));
        let mut nan = packed.clone();
        nan[12..16].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(decode(&nan), Err(CodecError::BadMax(_))));
        let mut cut = encode(1, 3, &[1.0, 2.0, 3.0]);
        cut.truncate(cut.len() - 1);
        assert!(decode(&cut).is_err());
    }
}
