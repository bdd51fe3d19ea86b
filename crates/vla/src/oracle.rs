//! Oracle reasoning texts: what an agent that knew the simulator's ground truth would say in
//! each AdaNav reasoning mode (description, summary, error correction, generic; AdaNav
//! Sec. 3, the four prompts of `ReasoningMode`). They are the supervision targets of the
//! embedded model's reasoning: built from the privileged semantic channel, the house plan,
//! the instruction alignment and the geodesic field, never from anything the model sees.
//!
//! Every text is in the word-level tokenizer's format: lowercase words, numbers and the
//! punctuation tokens `.` `,` `:` separated by single spaces ([`normalize_text`]). Room,
//! category and colour words are the simulator's own names ([`adanav_sim::RoomKind::name`],
//! [`adanav_sim::LandmarkCategory::name`], [`adanav_sim::ColorName::name`]), the words the
//! instruction generator uses ("the red sofa", "the living room").

use adanav_eval::ReasoningMode;
use adanav_sim::collision::point_segment_distance;
use adanav_sim::env::wrap_angle;
use adanav_sim::render::Frame;
use adanav_sim::{Episode, House, Pose};
use serde::{Deserialize, Serialize};

use adanav_model::error::{ModelError, Result};

/// Within this geodesic distance of the goal (metres) the stop clause is the active one:
/// VLN-CE's success radius, so "now: stop by the sofa" is said where stopping succeeds.
pub const NEAR_GOAL: f64 = 3.0;

/// The error correction's text where the agent is on track.
pub const ON_TRACK: &str = "i am on track .";

/// The oracle's text in every reasoning mode at one decision.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OracleTexts {
    /// Where the agent is and what it sees: `i am in the kitchen . i see the red sofa ahead .`
    pub description: String,
    /// Instruction progress: `done 1 of 3 . now : walk into the hallway .`
    pub summary: String,
    /// On or off the reference path, and how to recover.
    pub error_correction: String,
    /// The generic control prompt's target: room and active clause.
    pub generic: String,
}

impl OracleTexts {
    /// Whether the error correction says the agent is off track.
    pub fn off_track(&self) -> bool {
        self.error_correction != ON_TRACK
    }

    /// The text of `mode`.
    pub fn get(&self, mode: ReasoningMode) -> &str {
        match mode {
            ReasoningMode::Description => &self.description,
            ReasoningMode::Summary => &self.summary,
            ReasoningMode::ErrorCorrection => &self.error_correction,
            ReasoningMode::Generic => &self.generic,
        }
    }
}

/// Thresholds of the oracle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OracleConfig {
    /// Smallest share of the frame's pixels a landmark needs to be mentioned, fraction
    /// (default: 0.004, 16 pixels of a 64 x 64 frame).
    pub min_landmark_fraction: f64,
    /// Farthest nearest-pixel depth of a mentioned landmark, metres (default: 6.0).
    pub max_landmark_depth: f64,
    /// A landmark with `|bearing|` up to this is "ahead", degrees (default: 20).
    pub ahead_bearing_deg: f64,
    /// Off track beyond this distance from the reference-path polyline, metres (default: 1.0).
    pub off_track_distance: f64,
    /// Off track beyond this heading error against the geodesic direction, degrees
    /// (default: 60).
    pub off_track_heading_deg: f64,
    /// Most landmarks one description names (default: 2).
    pub max_landmarks: usize,
    /// Append the goal check to the summary: whether the landmark the stop clause names is
    /// in view, on which side and how far (`i see the blue table ahead 2 .`, whole metres
    /// from 1 to 5, or `i see no landmark .`; default false, the phase-10 format). Why:
    /// the gain of reasoning lies mostly in stopping at the right place, and the clause
    /// count cannot be told from the frames off the path, while whether a named object is
    /// in view and how big it looks can.
    pub summary_goal: bool,
}

impl Default for OracleConfig {
    fn default() -> Self {
        OracleConfig {
            min_landmark_fraction: 0.004,
            max_landmark_depth: 6.0,
            ahead_bearing_deg: 20.0,
            off_track_distance: 1.0,
            off_track_heading_deg: 60.0,
            max_landmarks: 2,
            summary_goal: false,
        }
    }
}

/// Everything the oracle needs about the agent at one decision, from ground truth.
#[derive(Debug, Clone, Copy)]
pub struct OracleInput<'a> {
    /// The house.
    pub house: &'a House,
    /// The episode (instruction, alignment, reference path).
    pub episode: &'a Episode,
    /// The agent's pose at the decision.
    pub pose: Pose,
    /// `Renderer::render_full` at `pose` (its semantic and depth channels are read).
    pub frame: &'a Frame,
    /// Heading of the geodesic shortest path from `pose`, radians, in [`Pose::heading`]'s
    /// convention (0 looks along -Z, positive is to the left).
    pub desired_heading: f64,
    /// Geodesic distance from `pose` to the goal, metres.
    pub distance_to_goal: f64,
    /// Reference-path index reached ([`progress_index`]).
    pub progress_index: usize,
}

/// One instruction clause: normalized text and the last reference-path index it describes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clause {
    /// [`normalize_text`] of the clause, without a trailing `.` or `,`.
    pub text: String,
    /// Last reference-path index the clause describes (inclusive).
    pub path_end: usize,
}

/// Lowercase `s` and put it in the tokenizer's format: `.` `,` `:` become separate tokens
/// (`;` becomes `,`, `!` and `?` become `.`), apostrophes are dropped ("don't" -> "dont"),
/// every other non-alphanumeric character (hyphens included) separates words, non-ASCII
/// letters are dropped, and tokens are joined by single spaces.
pub fn normalize_text(s: &str) -> String {
    let mut spaced = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        match c {
            'a'..='z' | '0'..='9' => spaced.push(c),
            'A'..='Z' => spaced.push(c.to_ascii_lowercase()),
            '.' | '!' | '?' => spaced.push_str(" . "),
            ',' | ';' => spaced.push_str(" , "),
            ':' => spaced.push_str(" : "),
            '\'' | '\u{2019}' | '`' => {}
            c if c.is_alphabetic() => {}
            _ => spaced.push(' '),
        }
    }
    spaced.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The instruction's clauses from `episode.alignment`, or the whole instruction as one clause
/// ending at the last reference point when the episode has no alignment. An error names the
/// episode when a span does not index the instruction or a clause has no words.
pub fn episode_clauses(episode: &Episode) -> Result<Vec<Clause>> {
    let text = &episode.instruction.instruction_text;
    let bad = |problem: String| ModelError::Data {
        episode_id: episode.episode_id.0.clone(),
        problem,
    };
    let last = episode.reference_path.len().saturating_sub(1);
    let spans: Vec<(usize, usize, usize)> = match &episode.alignment {
        Some(a) if !a.is_empty() => a
            .iter()
            .map(|c| (c.char_start, c.char_end, c.path_end))
            .collect(),
        _ => vec![(0, text.len(), last)],
    };
    spans
        .into_iter()
        .enumerate()
        .map(|(i, (start, end, path_end))| {
            let raw = text.get(start..end).ok_or_else(|| {
                bad(format!(
                    "alignment clause {i} spans bytes {start}..{end}, not a piece of the \
                     {}-byte instruction (regenerate the dataset)",
                    text.len()
                ))
            })?;
            let norm = normalize_text(raw);
            let trimmed = norm.trim_end_matches([' ', '.', ',']).to_string();
            if trimmed.is_empty() {
                return Err(bad(format!("alignment clause {i} ({raw:?}) has no words")));
            }
            Ok(Clause {
                text: trimmed,
                path_end,
            })
        })
        .collect()
}

/// Monotone progress along the reference path: the index of the reference point nearest to
/// `pos` (x-z plane) among `previous..=min(previous + 3, len - 1)`.
///
/// Why a window and not the global nearest point: reference paths pass close to themselves
/// (out of a room and back past its door, two sides of one wall), so the global nearest
/// point can jump backwards or far ahead; a perturbed agent must not "complete" clauses it
/// never walked, nor undo ones it did. With 1 m reference spacing, 3 points per decision is
/// more than a 3-primitive (0.75 m) macro can cover. 0 for an empty path.
pub fn progress_index(episode: &Episode, pos: [f64; 3], previous: usize) -> usize {
    let path = &episode.reference_path;
    let Some(last) = path.len().checked_sub(1) else {
        return 0;
    };
    let lo = previous.min(last);
    let hi = (lo + 3).min(last);
    let d2 = |q: &[f64; 3]| (q[0] - pos[0]).powi(2) + (q[2] - pos[2]).powi(2);
    // Ties go to the smaller index (first minimum) so progress is never overstated.
    (lo..=hi).fold(lo, |best, k| {
        if d2(&path[k]) < d2(&path[best]) {
            k
        } else {
            best
        }
    })
}

/// Distance from `pos` to the reference-path polyline on the x-z plane, metres (`inf` for
/// an empty path).
pub fn distance_to_path(episode: &Episode, pos: [f64; 3]) -> f64 {
    let p = [pos[0], pos[2]];
    let path: Vec<[f64; 2]> = episode
        .reference_path
        .iter()
        .map(|q| [q[0], q[2]])
        .collect();
    match path.len() {
        0 => f64::INFINITY,
        1 => ((p[0] - path[0][0]).powi(2) + (p[1] - path[0][1]).powi(2)).sqrt(),
        _ => path
            .windows(2)
            .map(|w| point_segment_distance(p, w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

/// The oracle's texts at one decision (see the module doc for the formats).
pub fn oracle_texts(input: &OracleInput, cfg: &OracleConfig) -> OracleTexts {
    let room = room_sentence(input);
    let active = active_clause(input);
    let mut summary = format!(
        "done {} of {} . now : {} .",
        active.done, active.total, active.text
    );
    if cfg.summary_goal {
        summary.push(' ');
        summary.push_str(&goal_sentence(input, cfg));
    }
    OracleTexts {
        description: format!("{room} {}", landmark_sentence(input, cfg)),
        summary,
        error_correction: correction(input, cfg),
        generic: format!("{room} now : {} .", active.text),
    }
}

fn room_sentence(input: &OracleInput) -> String {
    let p = input.pose.position;
    match input.house.room_at([p[0], p[2]]) {
        Some(r) => format!("i am in the {} .", r.kind.name()),
        None => "i am in a doorway .".to_string(),
    }
}

/// Whether a visible landmark is big and near enough to be mentioned.
fn mentioned(v: &adanav_sim::render::VisibleLandmark, cfg: &OracleConfig) -> bool {
    v.fraction >= cfg.min_landmark_fraction && v.min_depth <= cfg.max_landmark_depth
}

/// Where a landmark at `bearing` (radians, positive to the left) is: ahead within
/// `ahead_bearing_deg`, else on my left or right.
fn side(bearing: f64, cfg: &OracleConfig) -> &'static str {
    let ahead = cfg.ahead_bearing_deg.to_radians();
    if bearing > ahead {
        "on my left"
    } else if bearing < -ahead {
        "on my right"
    } else {
        "ahead"
    }
}

fn landmark_sentence(input: &OracleInput, cfg: &OracleConfig) -> String {
    let seen: Vec<String> = input
        .frame
        .visible_landmarks()
        .into_iter()
        .filter(|v| mentioned(v, cfg))
        .filter_map(|v| input.house.landmarks.get(v.id).map(|l| (v, l)))
        .take(cfg.max_landmarks)
        .map(|(v, l)| {
            let dir = side(v.bearing, cfg);
            format!("the {} {} {dir}", l.color.name(), l.category.name())
        })
        .collect();
    if seen.is_empty() {
        "i see no landmark .".to_string()
    } else {
        format!("i see {} .", seen.join(" and "))
    }
}

/// Where the stop clause's landmark is in the frame (see [`OracleConfig::summary_goal`]):
/// the house landmark whose colour and category the instruction's last clause names (the
/// one nearest the goal when several match), if it is visible as the description counts
/// visibility.
fn goal_sentence(input: &OracleInput, cfg: &OracleConfig) -> String {
    const NONE: &str = "i see no landmark .";
    let Some(last) = episode_clauses(input.episode)
        .ok()
        .and_then(|c| c.last().map(|c| c.text.clone()))
    else {
        return NONE.to_string();
    };
    let Some(goal) = input.episode.goals.first().map(|g| g.position) else {
        return NONE.to_string();
    };
    let named = |l: &&adanav_sim::house::Landmark| {
        last.contains(&format!("{} {}", l.color.name(), l.category.name()))
    };
    let gap = |l: &adanav_sim::house::Landmark| {
        let c = l.footprint.center();
        (c[0] - goal[0]).powi(2) + (c[1] - goal[2]).powi(2)
    };
    let Some(target) = input
        .house
        .landmarks
        .iter()
        .filter(named)
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
    else {
        return NONE.to_string();
    };
    match input
        .frame
        .visible_landmarks()
        .into_iter()
        .find(|v| v.id == target.id && mentioned(v, cfg))
    {
        Some(v) => {
            let dir = side(v.bearing, cfg);
            let metres = v.min_depth.round().clamp(1.0, 5.0) as u32;
            format!(
                "i see the {} {} {dir} {metres} .",
                target.color.name(),
                target.category.name()
            )
        }
        None => NONE.to_string(),
    }
}

struct Active {
    done: usize,
    total: usize,
    text: String,
}

fn active_clause(input: &OracleInput) -> Active {
    let clauses = episode_clauses(input.episode).unwrap_or_else(|_| {
        // Unusable alignment: the whole instruction as one clause (rollouts validate first).
        vec![Clause {
            text: normalize_text(&input.episode.instruction.instruction_text)
                .trim_end_matches([' ', '.', ','])
                .to_string(),
            path_end: input.episode.reference_path.len().saturating_sub(1),
        }]
    });
    let n = clauses.len();
    let p = input.progress_index;
    // A clause is done once the agent has reached its last point: consecutive clauses share
    // that point (one clause's end is the next one's start, e.g. the corner where "veer
    // right" begins), so waiting until the agent is past it would announce each clause only
    // after its first action was due. The last clause is the stop clause: only being near
    // the goal makes it active, and it is never done (stopping ends the episode).
    let by_progress = clauses[..n - 1]
        .iter()
        .take_while(|c| c.path_end <= p)
        .count();
    let done = if input.distance_to_goal < NEAR_GOAL {
        n - 1
    } else {
        by_progress
    };
    Active {
        done,
        total: n,
        text: clauses[done].text.clone(),
    }
}

fn correction(input: &OracleInput, cfg: &OracleConfig) -> String {
    let d = distance_to_path(input.episode, input.pose.position);
    let e = wrap_angle(input.desired_heading - input.pose.heading);
    if d <= cfg.off_track_distance && e.abs() <= cfg.off_track_heading_deg.to_radians() {
        return ON_TRACK.to_string();
    }
    // Positive heading change is a left turn (pose.rs), so e > 0 means the way is leftwards.
    let (side, turn) = if e.abs() > 135f64.to_radians() {
        ("behind me", "turn around")
    } else if e.abs() <= cfg.ahead_bearing_deg.to_radians() {
        // Off the path but already facing the way back to it: keep going.
        ("ahead", "move forward")
    } else if e > 0.0 {
        ("on my left", "turn left")
    } else {
        ("on my right", "turn right")
    };
    format!("i am off track . the path is {side} . i should {turn} .")
}

#[cfg(test)]
mod tests {
    use super::*;
    use adanav_sim::render::{test_house, Camera, Renderer};

    /// An episode in the two-room test house walking along z = 2 from the living room
    /// (x = 1) through the doorway (x = 5) into the kitchen (x = 8), one point per metre.
    fn episode(alignment: bool) -> Episode {
        let text = "Walk to the door. Go into the kitchen, then stop by the blue table.";
        let mut v = serde_json::json!({
            "episode_id": 7, "scene_id": "gen/0",
            "start_position": [1.0, 0.0, 2.0], "start_rotation": [0.0, 0.0, 0.0, 1.0],
            "goals": [{"position": [8.0, 0.0, 2.0]}],
            "instruction": {"instruction_text": text},
            "reference_path": (1..=8).map(|x| [x as f64, 0.0, 2.0]).collect::<Vec<_>>(),
        });
        if alignment {
            v["alignment"] = serde_json::json!([
                {"char_start": 0, "char_end": 17, "path_start": 0, "path_end": 4},
                {"char_start": 18, "char_end": 37, "path_start": 4, "path_end": 7},
                {"char_start": 39, "char_end": 67, "path_start": 4, "path_end": 7},
            ]);
        }
        serde_json::from_value(v).unwrap()
    }

    fn texts(ep: &Episode, pose: Pose, desired: f64, dist: f64, progress: usize) -> OracleTexts {
        let house = test_house::two_rooms();
        let frame = Renderer::new(&house)
            .render_full(&pose, &Camera::with_size(64, 64))
            .unwrap();
        let input = OracleInput {
            house: &house,
            episode: ep,
            pose,
            frame: &frame,
            desired_heading: desired,
            distance_to_goal: dist,
            progress_index: progress,
        };
        oracle_texts(&input, &OracleConfig::default())
    }

    fn at(x: f64, z: f64, heading: f64) -> Pose {
        Pose {
            position: [x, 0.0, z],
            heading,
        }
    }

    #[test]
    fn the_goal_check_says_where_the_stop_clause_landmark_is() {
        let ep = episode(true);
        let house = test_house::two_rooms();
        let render = |pose: Pose| {
            Renderer::new(&house)
                .render_full(&pose, &Camera::with_size(64, 64))
                .unwrap()
        };
        let cfg = OracleConfig {
            summary_goal: true,
            ..OracleConfig::default()
        };
        let summary = |pose: Pose, dist: f64, progress: usize| {
            let frame = render(pose);
            let input = OracleInput {
                house: &house,
                episode: &ep,
                pose,
                frame: &frame,
                desired_heading: 0.0,
                distance_to_goal: dist,
                progress_index: progress,
            };
            oracle_texts(&input, &cfg).summary
        };
        // The stop clause names the blue table; find where it stands and look at it.
        let table = house
            .landmarks
            .iter()
            .find(|l| l.color.name() == "blue" && l.category.name() == "table")
            .expect("the test house has a blue table");
        let c = table.footprint.center();
        // From 1.8 m east of its centre, facing it (heading pi/2 looks along -x).
        let from = at(c[0] + 1.8, c[1], std::f64::consts::FRAC_PI_2);
        let s = summary(from, 2.0, 6);
        assert!(
            s.starts_with(
                "done 2 of 3 . now : then stop by the blue table . i see the blue table ahead "
            ),
            "{s}"
        );
        let metres: u32 = s
            .trim_end_matches(" .")
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!((1..=3).contains(&metres), "{s}");
        // Facing away: not in view.
        let away = at(c[0] + 1.8, c[1], -std::f64::consts::FRAC_PI_2);
        assert!(
            summary(away, 2.0, 6).ends_with(". i see no landmark ."),
            "{}",
            summary(away, 2.0, 6)
        );
        // Off by default: the phase-10 format.
        let frame = render(from);
        let input = OracleInput {
            house: &house,
            episode: &ep,
            pose: from,
            frame: &frame,
            desired_heading: 0.0,
            distance_to_goal: 2.0,
            progress_index: 6,
        };
        assert_eq!(
            oracle_texts(&input, &OracleConfig::default()).summary,
            "done 2 of 3 . now : then stop by the blue table ."
        );
    }

    #[test]
    fn normalize_spaces_punctuation_and_drops_odd_characters() {
        assert_eq!(
            normalize_text("Walk past the Red-sofa; don't stop. Then: LEFT!"),
            "walk past the red sofa , dont stop . then : left ."
        );
        assert_eq!(normalize_text("  café  "), "caf");
        assert_eq!(normalize_text(""), "");
    }

    #[test]
    fn description_names_room_landmarks_and_their_sides() {
        let ep = episode(true);
        // From (2, 2) looking along -Z the red sofa (x 1..3, z 0.1..1) is straight ahead.
        let t = texts(&ep, at(2.0, 2.0, 0.0), 0.0, 6.0, 1);
        assert!(
            t.description
                .starts_with("i am in the living room . i see the red sofa ahead"),
            "{}",
            t.description
        );
        // Turned 40 deg left, the sofa is on the right.
        let t = texts(&ep, at(2.0, 2.0, 40f64.to_radians()), 0.0, 6.0, 1);
        assert!(
            t.description.contains("the red sofa on my right"),
            "{}",
            t.description
        );
        // In the doorway looking at the corner wall: no landmark, no room.
        let t = texts(&ep, at(5.05, 2.0, 0.0), 0.0, 3.5, 4);
        assert!(
            t.description.starts_with("i am in a doorway ."),
            "{}",
            t.description
        );
    }

    #[test]
    fn summary_tracks_clauses_and_the_stop_clause_near_the_goal() {
        let ep = episode(true);
        let pose = at(2.0, 2.0, -std::f64::consts::FRAC_PI_2);
        let summary = |p, d| texts(&ep, pose, pose.heading, d, p).summary;
        assert_eq!(summary(3, 6.0), "done 0 of 3 . now : walk to the door .");
        assert_eq!(summary(4, 4.0), "done 1 of 3 . now : go into the kitchen .");
        assert_eq!(
            summary(5, 2.9),
            "done 2 of 3 . now : then stop by the blue table ."
        );
        assert_eq!(
            texts(&ep, pose, pose.heading, 6.0, 3).generic,
            "i am in the living room . now : walk to the door ."
        );
        // Without alignment the whole instruction is the one (stop) clause.
        let whole = texts(&episode(false), pose, pose.heading, 6.0, 3).summary;
        assert_eq!(
            whole,
            "done 0 of 1 . now : walk to the door . go into the kitchen , then stop by the \
             blue table ."
        );
    }

    #[test]
    fn error_correction_signs_follow_the_heading_convention() {
        let ep = episode(true);
        let ec = |pose: Pose, desired: f64| texts(&ep, pose, desired, 5.0, 1).error_correction;
        let east = -std::f64::consts::FRAC_PI_2; // facing +X, along the path
        assert_eq!(ec(at(2.0, 2.0, east), east), "i am on track .");
        // The way is 90 deg to the left (positive heading change).
        assert_eq!(
            ec(at(2.0, 2.0, east), 0.0),
            "i am off track . the path is on my left . i should turn left ."
        );
        assert_eq!(
            ec(at(2.0, 2.0, 0.0), east),
            "i am off track . the path is on my right . i should turn right ."
        );
        assert_eq!(
            ec(at(2.0, 2.0, -east), east),
            "i am off track . the path is behind me . i should turn around ."
        );
        // 1.5 m beside the path, already facing the way back.
        assert_eq!(
            ec(at(2.0, 3.5, 0.3), 0.3),
            "i am off track . the path is ahead . i should move forward ."
        );
    }

    #[test]
    fn progress_is_monotone_and_local() {
        // Out along x and back: point 6 lies on top of point 0.
        let mut ep = episode(false);
        ep.reference_path = [0.0, 1.0, 2.0, 3.0, 2.0, 1.0, 0.0]
            .iter()
            .map(|&x| [x, 0.0, 2.0])
            .collect();
        assert_eq!(progress_index(&ep, [0.0, 0.0, 2.0], 0), 0);
        // Standing at the start again after the loop does not undo progress 5.
        assert_eq!(progress_index(&ep, [0.0, 0.0, 2.0], 5), 6);
        // At the far end after one decision: at most 3 points ahead.
        assert_eq!(progress_index(&ep, [3.0, 0.0, 2.0], 0), 3);
        assert_eq!(progress_index(&ep, [1.0, 0.0, 2.0], 3), 5);
        assert_eq!(progress_index(&ep, [1.0, 0.0, 2.0], 99), 6);
        ep.reference_path.clear();
        assert_eq!(progress_index(&ep, [1.0, 0.0, 2.0], 4), 0);
    }

    #[test]
    fn bad_alignment_is_an_error_naming_the_episode() {
        let mut ep = episode(true);
        if let Some(a) = ep.alignment.as_mut() {
            a[1].char_end = 500;
        }
        let e = episode_clauses(&ep).unwrap_err().to_string();
        assert!(e.starts_with("episode 7:") && e.contains("clause 1"), "{e}");
        let clauses = episode_clauses(&episode(true)).unwrap();
        assert_eq!(clauses[2].text, "then stop by the blue table");
        assert_eq!(clauses[0].path_end, 4);
    }
}
