//! The manual calibration: from four or more pixel/floor pairs, the image-to-floor
//! homography by normalised DLT, and from it the camera's focal length, tilt, height and
//! floor pose.

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::{apply, from_array, invert, median, to_array, CalibError, Calibration, PixelFloor};

/// A manual calibration from pixel/floor pairs ((u, v), (x_m, y_m)): the homography by
/// normalised DLT, then focal length, tilt, height and the camera's floor pose from it
/// (square pixels, principal point at the image centre, no roll).
pub fn manual(pairs: &[PixelFloor], width: u32, height: u32) -> Result<Calibration, CalibError> {
    if pairs.len() < 4 {
        return Err(CalibError::TooFew { need: 4, have: pairs.len(), what: "pixel/floor pairs" });
    }
    let g = dlt(pairs.iter().map(|(px, fl)| (*fl, *px)).collect::<Vec<_>>().as_slice())?; // floor -> image
    let (cx, cy) = (f64::from(width) / 2.0, f64::from(height) / 2.0);
    let t = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let gc = t * from_array(&g);
    let (g1, g2, g3) = (gc.column(0), gc.column(1), gc.column(2));
    let ortho = -(g1[0] * g2[0] + g1[1] * g2[1]) / (g1[2] * g2[2]);
    let norms = (g1[0].powi(2) + g1[1].powi(2) - g2[0].powi(2) - g2[1].powi(2)) / (g2[2].powi(2) - g1[2].powi(2));
    let f2 = if ortho.is_finite() && ortho > 0.0 { ortho } else { norms };
    if !(f2.is_finite() && f2 > 0.0) {
        return Err(CalibError::Degenerate);
    }
    let f = f2.sqrt();
    let kinv = |c: nalgebra::VectorView3<f64>| Vector3::new(c[0] / f, c[1] / f, c[2]);
    let (m1, m2, m3) = (kinv(g1), kinv(g2), kinv(g3));
    let lambda = 2.0 / (m1.norm() + m2.norm());
    let mut r1 = m1 * lambda;
    let mut r2 = m2 * lambda;
    let mut tr = m3 * lambda;
    let mut r3 = r1.cross(&r2);
    let centre = |r1: &Vector3<f64>, r2: &Vector3<f64>, r3: &Vector3<f64>, t: &Vector3<f64>| {
        Vector3::new(-r1.dot(t), -r2.dot(t), -r3.dot(t))
    };
    let mut c = centre(&r1, &r2, &r3, &tr);
    if c.z < 0.0 {
        r1 = -r1;
        r2 = -r2;
        tr = -tr;
        r3 = r1.cross(&r2);
        c = centre(&r1, &r2, &r3, &tr);
    }
    // The optical axis in the floor frame: (r1.z, r2.z, r3.z).
    let tilt = (-r3.z).clamp(-1.0, 1.0).asin();
    let yaw = r2.z.atan2(r1.z);
    let h = invert(&g).ok_or(CalibError::Degenerate)?;
    let mut errs: Vec<f64> = pairs
        .iter()
        .filter_map(|(px, fl)| apply(&h, px[0], px[1]).map(|p| (p[0] - fl[0]).hypot(p[1] - fl[1])))
        .collect();
    Ok(Calibration {
        focal_px: f,
        tilt_rad: tilt,
        height_m: c.z,
        image_to_ground: h,
        width,
        height,
        method: "points".into(),
        pos_m: Some([c.x, c.y]),
        yaw_rad: Some(yaw),
        samples: pairs.len(),
        residual: median(&mut errs).unwrap_or(0.0),
        algorithm: None,
        uncertainty: None,
        notes: Vec::new(),
    })
}

/// The homography taking `from` to `to` points, by DLT on Hartley-normalised points.
fn dlt(pairs: &[([f64; 2], [f64; 2])]) -> Result<[[f64; 3]; 3], CalibError> {
    let norm = |pts: Vec<[f64; 2]>| -> Result<Matrix3<f64>, CalibError> {
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n);
        let d = pts.iter().map(|p| (p[0] - mx).hypot(p[1] - my)).sum::<f64>() / n;
        if d < 1e-9 {
            return Err(CalibError::Degenerate);
        }
        let s = std::f64::consts::SQRT_2 / d;
        Ok(Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0))
    };
    let ta = norm(pairs.iter().map(|p| p.0).collect())?;
    let tb = norm(pairs.iter().map(|p| p.1).collect())?;
    let mut a = DMatrix::<f64>::zeros(2 * pairs.len(), 9);
    for (i, (p, q)) in pairs.iter().enumerate() {
        let p = ta * Vector3::new(p[0], p[1], 1.0);
        let q = tb * Vector3::new(q[0], q[1], 1.0);
        let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
        let rows = [[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u], [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]];
        for (k, row) in rows.iter().enumerate() {
            for (j, val) in row.iter().enumerate() {
                a[(2 * i + k, j)] = *val;
            }
        }
    }
    // The null vector of A: the eigenvector of A^T A with the least eigenvalue.
    let ata = a.transpose() * &a;
    let eig = nalgebra::SymmetricEigen::new(ata);
    let (imin, _) =
        eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).ok_or(CalibError::Degenerate)?;
    let mut sorted: Vec<f64> = eig.eigenvalues.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    if sorted.len() > 1 && sorted[1] < 1e-10 * sorted[sorted.len() - 1].max(1e-300) {
        return Err(CalibError::Degenerate);
    }
    let h = eig.eigenvectors.column(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let tb_inv = tb.try_inverse().ok_or(CalibError::Degenerate)?;
    let full = tb_inv * hn * ta;
    if full[(2, 2)].abs() < 1e-12 {
        return Err(CalibError::Degenerate);
    }
    Ok(to_array(&(full / full[(2, 2)])))
}
