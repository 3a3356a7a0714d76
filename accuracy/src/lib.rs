//! Accuracy against the simulator's ground truth. The whole pipeline runs in one process
//! on one simulated clock: the crowd, every site camera's virtual view through the real
//! edge-camera pipeline, the patrol robot's RGB-D view through the real robot-agent
//! perception, and the real hub state fusing them. A second hub state is fed the truth
//! itself (true positions, facings and sizes, as a perfect source), so the heatmaps are
//! compared kernel for kernel.

use std::path::Path;

use crowd_sim::{Scenario, VirtualCamera, World};
use fusion_hub::state::{Family, HubState};
use fusion_hub::ClockMode;
use proto::{DetectionFrame, Person, Source, SourceKind};
use site::{CameraModel, Site};

/// The figures the hub issue asks for.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figures {
    pub minutes: f64,
    pub sources: usize,
    /// Per 10 s window, |mean fused count − mean true count| / mean true count, in %.
    pub count_err_pct_median: f64,
    pub count_err_pct_max: f64,
    pub true_people_mean: f64,
    pub fused_people_mean: f64,
    /// Distance from each true person to the fused track matched to them, metres.
    pub pos_err_median_m: f64,
    pub pos_err_p90_m: f64,
    /// Share of true person-seconds with two or more fused tracks on them, in %.
    pub double_count_pct: f64,
    /// Share of true person-seconds with no fused track within 1 m, in %.
    pub missed_pct: f64,
    /// Identity, as CLEAR MOT counts it: a true person keeps the fused track matched to
    /// them while it is still within 1 m; a switch is a new track matched to them in its
    /// place (the old one broke, or went to someone else). Per true person-minute.
    pub id_switches_per_person_min: f64,
    /// Identity: the mean number of distinct fused tracks matched to each true person
    /// over their stay (1 = one track from arrival to departure).
    pub fused_ids_per_person: f64,
    /// Pearson correlation of the fused `all` heatmap with the truth-fed one.
    pub heat_corr: f64,
    /// Each counting line's crossings, by the hub and by the truth.
    pub lines: Vec<LineFigure>,
    /// Over every line, |hub - truth| of entries and of exits over the truth's total, in %.
    pub line_count_err_pct: f64,
    /// Each zone's visits and median dwell, by the hub and by the truth.
    pub zones: Vec<ZoneFigure>,
}

/// One line: crossings of the fused tracks, and the true people's crossings (`Crossings`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct LineFigure {
    pub line: String,
    pub entries: u32,
    pub exits: u32,
    pub truth_entries: u32,
    pub truth_exits: u32,
}

/// One zone: visits ended and their median dwell, of the fused tracks and of the truth.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ZoneFigure {
    pub zone: String,
    pub visits: u32,
    pub truth_visits: u32,
    pub dwell_median_s: f32,
    pub truth_dwell_median_s: f32,
    /// |hub - truth| / truth median dwell, in %.
    pub dwell_median_err_pct: f64,
}

/// The true crossings of each counting line: every step of a true person's path that
/// crosses the segment, inward an entry and outward an exit. Exact geometry on the
/// simulator's positions, with none of the hub's bands and hand-overs, so the hub's
/// counting rules are held to what people did, not to themselves.
#[derive(Default)]
struct Crossings {
    last: std::collections::HashMap<u64, [f64; 2]>,
    entries: Vec<u32>,
    exits: Vec<u32>,
}

impl Crossings {
    fn step(&mut self, lines: &[site::LineConfig], people: &[(u64, [f64; 2])]) {
        self.entries.resize(lines.len(), 0);
        self.exits.resize(lines.len(), 0);
        for &(id, p) in people {
            let Some(q) = self.last.insert(id, p) else { continue };
            for (k, line) in lines.iter().enumerate() {
                match line.crossed(q, p, 0.0) {
                    Some(1) => self.entries[k] += 1,
                    Some(_) => self.exits[k] += 1,
                    None => {}
                }
            }
        }
    }
}

/// The true visits to each zone: each true person's own, by the hub's definition of a visit
/// (from the first second inside to the last, going on within `ZONE_BAND_M` of the zone and
/// ending once over `VISIT_GRACE_S` away or gone), but on true identities, so with none of
/// the hand-overs the hub needs for broken tracks.
#[derive(Default)]
struct TrueVisits {
    open: std::collections::HashMap<(u64, usize), (u64, u64)>,
    dwell_s: Vec<Vec<u32>>,
}

impl TrueVisits {
    fn second(&mut self, zones: &[site::ZoneConfig], sec: u64, people: &[(u64, [f64; 2])]) {
        use fusion_hub::flows::{near, VISIT_GRACE_S, ZONE_BAND_M};
        self.dwell_s.resize(zones.len(), Vec::new());
        for &(id, p) in people {
            for (k, zone) in zones.iter().enumerate() {
                match self.open.get_mut(&(id, k)) {
                    Some(v) if near(zone, p, ZONE_BAND_M) => v.1 = sec,
                    None if zone.contains(p[0], p[1]) => {
                        self.open.insert((id, k), (sec, sec));
                    }
                    _ => {}
                }
            }
        }
        let here: std::collections::HashSet<u64> = people.iter().map(|p| p.0).collect();
        let dwell = &mut self.dwell_s;
        self.open.retain(|&(id, k), &mut (first, last)| {
            let over = !here.contains(&id) || sec - last > VISIT_GRACE_S;
            if over {
                dwell[k].push((last - first + 1) as u32);
            }
            !over
        });
    }
}

/// Lines of the fused `all` statistics against the true crossings, and zones against the
/// true visits.
fn flows(hub: &HubState, crossed: &Crossings, visits: &TrueVisits) -> (Vec<LineFigure>, f64, Vec<ZoneFigure>) {
    let Some(h) = hub.stats("all") else { return (vec![], 0.0, vec![]) };
    let lines: Vec<LineFigure> = h
        .lines
        .iter()
        .enumerate()
        .map(|(k, a)| LineFigure {
            line: a.line.clone(),
            entries: a.entries,
            exits: a.exits,
            truth_entries: crossed.entries.get(k).copied().unwrap_or(0),
            truth_exits: crossed.exits.get(k).copied().unwrap_or(0),
        })
        .collect();
    let off: u32 = lines.iter().map(|l| l.entries.abs_diff(l.truth_entries) + l.exits.abs_diff(l.truth_exits)).sum();
    let total: u32 = lines.iter().map(|l| l.truth_entries + l.truth_exits).sum();
    let zones = h
        .zones
        .iter()
        .enumerate()
        .map(|(k, a)| {
            let truth: &[u32] = visits.dwell_s.get(k).map_or(&[], |v| v.as_slice());
            let median = fusion_hub::flows::quantile(truth, 0.5);
            ZoneFigure {
                zone: a.zone.clone(),
                visits: a.visits,
                truth_visits: truth.len() as u32,
                dwell_median_s: a.dwell_median_s,
                truth_dwell_median_s: median,
                dwell_median_err_pct: f64::from((a.dwell_median_s - median).abs()) / f64::from(median.max(1.0)) * 100.0,
            }
        })
        .collect();
    (lines, f64::from(off) / f64::from(total.max(1)) * 100.0, zones)
}

/// One-to-one pairs of `fused` tracks and true people `at`, nearest first, within 1 m,
/// among those not `used` yet (marked as they are paired): (distance, track, person).
fn nearest_pairs(
    fused: &[[f64; 2]],
    at: &[[f64; 2]],
    f_used: &mut [bool],
    t_used: &mut [bool],
) -> Vec<(f64, usize, usize)> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (fi, f) in fused.iter().enumerate().filter(|(fi, _)| !f_used[*fi]) {
        for (ti, p) in at.iter().enumerate().filter(|(ti, _)| !t_used[*ti]) {
            let d = (p[0] - f[0]).hypot(p[1] - f[1]);
            if d <= 1.0 {
                pairs.push((d, fi, ti));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    pairs.retain(|&(_, fi, ti)| {
        let free = !f_used[fi] && !t_used[ti];
        if free {
            (f_used[fi], t_used[ti]) = (true, true);
        }
        free
    });
    pairs
}

/// Fused-track identity over true people, the CLEAR MOT way.
#[derive(Default)]
struct Identity {
    /// True person -> the fused track matched now, and every one ever matched.
    matched: std::collections::HashMap<u64, (u64, std::collections::BTreeSet<u64>)>,
    switches: u64,
}

impl Identity {
    /// One second: each true person keeps their fused track while it is within 1 m and
    /// no one else's; the others are matched nearest first, and a person matched to a
    /// track other than their last one is a switch.
    fn second(&mut self, people: &[(u64, [f64; 2])], fused: &[[f64; 2]], ids: &[u64]) {
        let d = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let (mut f_used, mut t_used) = (vec![false; fused.len()], vec![false; people.len()]);
        for (ti, (pid, pp)) in people.iter().enumerate() {
            let Some(&(last, _)) = self.matched.get(pid) else { continue };
            if let Some(fi) = ids.iter().position(|&id| id == last) {
                if !f_used[fi] && d(*pp, fused[fi]) <= 1.0 {
                    f_used[fi] = true;
                    t_used[ti] = true;
                }
            }
        }
        let at: Vec<[f64; 2]> = people.iter().map(|p| p.1).collect();
        for (_, fi, ti) in nearest_pairs(fused, &at, &mut f_used, &mut t_used) {
            let m = self.matched.entry(people[ti].0).or_insert((ids[fi], Default::default()));
            if m.0 != ids[fi] {
                self.switches += 1;
                m.0 = ids[fi];
            }
            m.1.insert(ids[fi]);
        }
    }
}

const DT: f64 = 0.1;
const S: u64 = 1_000_000_000;
/// Where the simulated clock starts, seconds since the Unix epoch (on a whole hour).
pub const EPOCH_S: u64 = 1_800_000_000;
const EPOCH_NS: u64 = EPOCH_S * S;

/// A frame of `people` at `t_s` seconds of the simulated clock.
pub fn frame(kind: SourceKind, id: &str, seq: u64, t_s: f64, people: Vec<Person>) -> DetectionFrame {
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind, id: id.to_string() },
        seq,
        stamp_ns: EPOCH_NS + (t_s * 1e9).round() as u64,
        robot_pose: None,
        people,
    }
}

/// Every true person of `world` as a perfect source would report them.
pub fn truth_people(world: &World) -> Vec<Person> {
    world
        .people()
        .iter()
        .map(|p| Person {
            track: p.id,
            pos_map_m: [p.pos_m[0] as f32, p.pos_m[1] as f32],
            facing_rad: p.facing_rad as f32,
            facing_conf: 1.0,
            height_m: Some(p.height_m as f32),
            shoulder_m: Some(p.shoulder_m as f32),
            hip_m: Some(p.hip_m as f32),
            posture: p.posture,
            mask: p.mask,
            conf: 1.0,
        })
        .collect()
}

fn pearson(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().map(|v| f64::from(*v)).sum::<f64>() / n, b.iter().map(|v| f64::from(*v)).sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (f64::from(*x) - ma, f64::from(*y) - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs `minutes` of `scenario` and measures.
///
/// Long by design: one simulated clock steps every process of the pipeline in a fixed order each
/// tick; the steps share the run's state, and kept in one reading the order is plain (a measuring
/// tool, not deployed).
pub fn evaluate(
    site_dir: &Path,
    minutes: f64,
    seed: u64,
    scenario: Scenario,
    with_robot: bool,
) -> anyhow::Result<Figures> {
    let site = Site::load(site_dir)?;
    let mut world = World::new(&site, scenario.clone(), seed);
    let mut hub = HubState::new(&site, ClockMode::Source);
    // The truth is fed as a source of its own, which no site file names.
    let mut truth_site = site.clone();
    truth_site.config.hub.accept_unknown_sources = true;
    let mut truth = HubState::new(&truth_site, ClockMode::Source);
    let mut cams: Vec<(String, u32, VirtualCamera, edge_camera::Pipeline)> = site
        .config
        .cameras
        .iter()
        .map(|c| {
            let model = CameraModel::from_config(c);
            let every = (1.0 / c.fps.max(0.1) / DT).round().max(1.0) as u32;
            let eye = VirtualCamera::new(model.clone(), 1.5, seed ^ edge_camera::fnv(&c.id));
            (c.id.clone(), every, eye, edge_camera::Pipeline::new(model).within(site.grid))
        })
        .collect();
    let mut robot = match (with_robot, site.config.robots.first()) {
        (true, Some(rc)) => Some((
            rc.clone(),
            robot_agent::Patrol::new(&site, rc)?,
            robot_agent::head_camera(rc, seed),
            perception::track::Tracker::new(1.0, 1.5),
        )),
        _ => None,
    };
    let mut seqs = vec![0u64; cams.len() + 2];
    let steps = (minutes * 60.0 / DT).round() as u64;
    let (mut true_counts, mut fused_counts) = (Vec::new(), Vec::new());
    let (mut errors, mut doubled, mut missed, mut person_s) = (Vec::new(), 0u64, 0u64, 0u64);
    let mut identity = Identity::default();
    let mut crossed = Crossings::default();
    let mut true_visits = TrueVisits::default();
    let bar = progress_bar::bar(Some(steps), "accuracy");
    for n in 1..=steps {
        bar.inc(1);
        let t = n as f64 * DT;
        world.advance_to(t);
        for (k, (id, every, eye, pipe)) in cams.iter_mut().enumerate() {
            if n % u64::from(*every) == 0 {
                let obs = eye.observe(&world);
                let people = pipe.process(t, obs.iter().map(|o| &o.keypoints), |_| {});
                seqs[k] += 1;
                let f = frame(SourceKind::Camera, id, seqs[k], t, people);
                let src = f.source.clone();
                hub.ingest(&f, &src, 0).map_err(|e| anyhow::anyhow!("camera frame refused: {e}"))?;
            }
        }
        if let Some((rc, patrol, eye, tracker)) = &mut robot {
            patrol.step(DT, || {});
            let every = (1.0 / rc.fps.max(0.1) / DT).round().max(1.0) as u64;
            if n % every == 0 {
                let pose = patrol.camera_pose(rc.camera_height_m);
                let seen = eye.observe(&world, &pose);
                let people = robot_agent::perceive(tracker, t, &eye.model_at(&pose), &pose, &seen);
                let k = cams.len();
                seqs[k] += 1;
                let mut f = frame(SourceKind::Robot, &rc.id, seqs[k], t, people);
                f.robot_pose = Some(patrol.pose());
                let src = f.source.clone();
                hub.ingest(&f, &src, 0).map_err(|e| anyhow::anyhow!("robot frame refused: {e}"))?;
            }
        }
        let k = cams.len() + 1;
        seqs[k] += 1;
        let true_paths: Vec<(u64, [f64; 2])> = world.people().iter().map(|p| (p.id, p.pos_m)).collect();
        crossed.step(&site.config.lines, &true_paths);
        let f = frame(SourceKind::Camera, "truth", seqs[k], t, truth_people(&world));
        let src = f.source.clone();
        truth.ingest(&f, &src, 0).map_err(|e| anyhow::anyhow!("truth frame refused: {e}"))?;
        // Once a second, compare who the hub thinks is there with who is.
        if n % 10 == 0 && t >= 5.0 {
            let now = EPOCH_NS + (t * 1e9).round() as u64;
            let (fused, fused_ids): (Vec<[f64; 2]>, Vec<u64>) =
                hub.fusion.present(now).map(|tr| (tr.pos_m, tr.id)).unzip();
            let people = world.people();
            true_counts.push(people.len() as f64);
            fused_counts.push(fused.len() as f64);
            // One-to-one: nearest pairs first, within 1 m. A true person left without a
            // track is missed; a fused track left over next to a true person counts them
            // twice.
            let at: Vec<[f64; 2]> = people.iter().map(|p| p.pos_m).collect();
            let (mut f_used, mut t_used) = (vec![false; fused.len()], vec![false; people.len()]);
            errors.extend(nearest_pairs(&fused, &at, &mut f_used, &mut t_used).into_iter().map(|(d, _, _)| d));
            let mut twice = vec![false; people.len()];
            for (_, f) in fused.iter().enumerate().filter(|(fi, _)| !f_used[*fi]) {
                let near = people
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (i, (p.pos_m[0] - f[0]).hypot(p.pos_m[1] - f[1])))
                    .filter(|(_, d)| *d <= 1.0)
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((i, _)) = near {
                    twice[i] = true;
                }
            }
            let true_people: Vec<(u64, [f64; 2])> = people.iter().map(|p| (p.id, p.pos_m)).collect();
            true_visits.second(&site.config.zones, now / 1_000_000_000, &true_people);
            identity.second(&true_people, &fused, &fused_ids);
            person_s += people.len() as u64;
            missed += t_used.iter().filter(|u| !**u).count() as u64;
            doubled += twice.iter().filter(|d| **d).count() as u64;
        }
    }
    let mut window_errs: Vec<f64> = true_counts
        .chunks(10)
        .zip(fused_counts.chunks(10))
        .filter(|(t, _)| t.iter().sum::<f64>() > 0.0)
        .map(|(t, f)| (f.iter().sum::<f64>() - t.iter().sum::<f64>()).abs() / t.iter().sum::<f64>() * 100.0)
        .collect();
    let heat = hub.grid(Family::Heat, "all").unwrap_or_default();
    let truth_heat = truth.grid(Family::Heat, "all").unwrap_or_default();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let pct = |a: u64| a as f64 / person_s.max(1) as f64 * 100.0;
    bar.finish_and_clear();
    let (lines, line_count_err_pct, zones) = flows(&hub, &crossed, &true_visits);
    Ok(Figures {
        minutes,
        sources: cams.len() + usize::from(robot.is_some()),
        count_err_pct_median: quantile(&mut window_errs.clone(), 0.5),
        count_err_pct_max: window_errs.iter_mut().map(|v| *v).fold(0.0, f64::max),
        true_people_mean: mean(&true_counts),
        fused_people_mean: mean(&fused_counts),
        pos_err_median_m: quantile(&mut errors.clone(), 0.5),
        pos_err_p90_m: quantile(&mut errors, 0.9),
        double_count_pct: pct(doubled),
        missed_pct: pct(missed),
        id_switches_per_person_min: identity.switches as f64 / (person_s.max(1) as f64 / 60.0),
        fused_ids_per_person: mean(&identity.matched.values().map(|m| m.1.len() as f64).collect::<Vec<_>>()),
        heat_corr: pearson(&heat, &truth_heat),
        lines,
        line_count_err_pct,
        zones,
    })
}

#[cfg(test)]
mod tests {
    use super::{Crossings, Identity};

    /// The true crossings are the paths' own: in through the segment on the slant is an
    /// entry, back out an exit, round the line's end nothing, and a step of 2 cm across
    /// it a crossing (the truth has no band: the hub's counter is what must ignore jitter,
    /// and a true path does not jitter).
    #[test]
    fn true_crossings_are_the_steps_across_the_segment() {
        let door = site::LineConfig { id: "door".into(), a: [0.0, 1.0], b: [4.0, 1.0], inward: [0.0, 1.0] };
        let mut c = Crossings::default();
        let paths: [&[[f64; 2]]; 3] = [
            &[[3.6, 0.6], [3.9, 0.95], [4.2, 1.3], [4.5, 1.6], [4.1, 1.2], [3.8, 0.9]],
            &[[4.6, 0.5], [4.6, 1.5], [2.0, 1.5]],
            &[[1.0, 0.99], [1.0, 1.01]],
        ];
        for (id, path) in paths.iter().enumerate() {
            for p in path.iter() {
                c.step(std::slice::from_ref(&door), &[(id as u64, *p)]);
            }
        }
        assert_eq!((c.entries[0], c.exits[0]), (2, 1));
    }

    /// Two people side by side whose fused tracks' nearest pairing flips with the noise
    /// keep their tracks (no switch); a track broken and replaced is one switch, and a
    /// track taken over by the other person is a switch for them.
    #[test]
    fn identity_counts_breaks_and_swaps_but_not_a_flipping_nearest_pairing() {
        let mut id = Identity::default();
        let people = [(1, [0.0, 0.0]), (2, [0.8, 0.0])];
        for t in 0..10 {
            // The estimates wobble so that each track is nearer the other person every
            // other second.
            let w = if t % 2 == 0 { 0.0 } else { 0.5 };
            id.second(&people, &[[w, 0.0], [0.8 - w, 0.0]], &[10, 20]);
        }
        assert_eq!(id.switches, 0);
        // Track 10 breaks: person 1 is now held by track 30.
        id.second(&people, &[[0.0, 0.0], [0.8, 0.0]], &[30, 20]);
        assert_eq!(id.switches, 1);
        // Track 20 wanders off (over 1 m) and track 30 ends up on person 2, leaving
        // person 1 with no track.
        id.second(&people, &[[1.3, 0.0], [4.0, 0.0]], &[30, 20]);
        assert_eq!(id.switches, 2);
        assert_eq!(id.matched[&1].1.len(), 2);
        assert_eq!(id.matched[&2].1.len(), 2);
    }
}
