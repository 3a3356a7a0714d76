//! What the simulated people do: the site's crowd, or a fixed script of walkers.

/// The behaviour a `World` simulates.
#[derive(Debug, Clone, PartialEq)]
pub enum Scenario {
    /// Poisson arrivals at the site's entrances; people queue at stalls, sit, wander, leave.
    Crowd,
    /// Exactly these people (ids 1.. in this order) and no arrivals.
    Scripted(Vec<Walker>),
}

/// One scripted person walking straight segments between waypoints (map frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    pub waypoints: Vec<[f64; 2]>,
    pub speed_mps: f64,
    /// The person appears at the first waypoint at this time and is absent before it.
    pub start_s: f64,
    /// Walk back and forth along the waypoints forever; otherwise stop at the last one.
    pub repeat: bool,
}

/// A `--scenario` string that does not parse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("unknown scenario `{0}` (expected `crowd` or `walk:x0,y0;x1,y1;...[@speed]`)")]
    Unknown(String),
    #[error("bad waypoint `{0}` (expected `x,y` in metres)")]
    Waypoint(String),
    #[error("bad speed `{0}` (expected a positive number of m/s)")]
    Speed(String),
    #[error("a walk needs at least one waypoint")]
    Empty,
}

/// Speed of a `walk:` scenario that names none.
pub const DEFAULT_WALK_SPEED_MPS: f64 = 1.2;

impl Scenario {
    /// Parses `crowd` or `walk:x0,y0;x1,y1;...[@speed]` (one walker, repeating, from t = 0).
    pub fn parse(s: &str) -> Result<Scenario, ScenarioError> {
        let s = s.trim();
        if s == "crowd" {
            return Ok(Scenario::Crowd);
        }
        let Some(rest) = s.strip_prefix("walk:") else {
            return Err(ScenarioError::Unknown(s.to_string()));
        };
        let (points, speed_mps) = match rest.split_once('@') {
            Some((points, speed)) => {
                let v: f64 = speed.trim().parse().map_err(|_| ScenarioError::Speed(speed.to_string()))?;
                if !(v.is_finite() && v > 0.0) {
                    return Err(ScenarioError::Speed(speed.to_string()));
                }
                (points, v)
            }
            None => (rest, DEFAULT_WALK_SPEED_MPS),
        };
        let waypoints =
            points.split(';').filter(|p| !p.trim().is_empty()).map(parse_point).collect::<Result<Vec<_>, _>>()?;
        if waypoints.is_empty() {
            return Err(ScenarioError::Empty);
        }
        Ok(Scenario::Scripted(vec![Walker { waypoints, speed_mps, start_s: 0.0, repeat: true }]))
    }
}

impl std::str::FromStr for Scenario {
    type Err = ScenarioError;

    fn from_str(s: &str) -> Result<Scenario, ScenarioError> {
        Scenario::parse(s)
    }
}

fn parse_point(p: &str) -> Result<[f64; 2], ScenarioError> {
    let bad = || ScenarioError::Waypoint(p.to_string());
    let (x, y) = p.split_once(',').ok_or_else(bad)?;
    let x: f64 = x.trim().parse().map_err(|_| bad())?;
    let y: f64 = y.trim().parse().map_err(|_| bad())?;
    if !(x.is_finite() && y.is_finite()) {
        return Err(bad());
    }
    Ok([x, y])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn walk(points: &[[f64; 2]], speed_mps: f64) -> Scenario {
        Scenario::Scripted(vec![Walker { waypoints: points.to_vec(), speed_mps, start_s: 0.0, repeat: true }])
    }

    #[test]
    fn scenario_strings_parse() {
        let cases: [(&str, Result<Scenario, ScenarioError>); 8] = [
            ("crowd", Ok(Scenario::Crowd)),
            (" crowd ", Ok(Scenario::Crowd)),
            ("walk:1,2;3,4", Ok(walk(&[[1.0, 2.0], [3.0, 4.0]], 1.2))),
            ("walk:1.5,2;3,4.25;@0.8", Ok(walk(&[[1.5, 2.0], [3.0, 4.25]], 0.8))),
            ("walk:1,2", Ok(walk(&[[1.0, 2.0]], 1.2))),
            ("walk:1;3,4", Err(ScenarioError::Waypoint("1".into()))),
            ("walk:1,2@-1", Err(ScenarioError::Speed("-1".into()))),
            ("stroll", Err(ScenarioError::Unknown("stroll".into()))),
        ];
        for (text, expected) in cases {
            assert_eq!(Scenario::parse(text), expected, "{text}");
        }
        assert_eq!(Scenario::parse("walk:"), Err(ScenarioError::Empty));
    }
}
