//! temporary diagnostics
#[test]
fn diag() {
    use proto::Posture;
    let site = crate::tests::foodcourt();
    let mut w = crate::World::new(&site, crate::Scenario::Crowd, 7);
    let mut close = 0usize; let mut closest = f64::MAX;
    let mut still: std::collections::BTreeMap<u64,(f64,[f64;2],f64)> = Default::default();
    let t0 = std::time::Instant::now();
    while w.time_s() < 600.0 {
        w.step();
        let ps = w.people();
        for a in 0..ps.len() { for b in a+1..ps.len() {
            if ps[a].posture == Posture::Sitting || ps[b].posture == Posture::Sitting { continue; }
            let d = (ps[a].pos_m[0]-ps[b].pos_m[0]).hypot(ps[a].pos_m[1]-ps[b].pos_m[1]);
            if d < 0.3 { close += 1; if close % 50 == 0 { eprintln!("close t={:.1} {:?} {:?} {:?} {:?}", w.time_s(), ps[a].pos_m, ps[a].posture, ps[b].pos_m, ps[b].posture); } } closest = closest.min(d);
        }}
        for p in ps {
            let e = still.entry(p.id).or_insert((w.time_s(), p.pos_m, 0.0));
            if p.posture == Posture::Walking && p.speed_mps < 0.3 { e.2 += 0.1; if (e.2 * 10.0).round() as i64 % 20 == 0 { eprintln!("slow {} at {:?} t={:.1}", p.id, p.pos_m, w.time_s()); } }
        }
    }
    eprintln!("elapsed {:?}", t0.elapsed());
    eprintln!("close pair-steps {close}, closest {closest}");
    let mut slow: Vec<_> = still.iter().filter(|(_, v)| v.2 > 3.0).map(|(k,v)| (*k, v.2)).collect();
    slow.sort_by(|a,b| b.1.total_cmp(&a.1));
    eprintln!("slow walkers (>3 s below 0.3 m/s): {} {:?}", slow.len(), &slow[..slow.len().min(10)]);
    let t1 = std::time::Instant::now();
    let _n = crate::nav::NavGrid::new(&site.map);
    eprintln!("nav {:?}", t1.elapsed());
    for p in w.people() { eprintln!("{} {:?} {:.2} {:?} {:.2}", p.id, p.pos_m, p.facing_rad, p.posture, p.speed_mps); }
}
