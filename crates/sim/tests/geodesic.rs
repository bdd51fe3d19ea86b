//! Geodesic distance accuracy and the shortest-path follower.

use std::sync::Arc;

use adanav_sim::collision::Collider;
use adanav_sim::config::AgentConfig;
use adanav_sim::env::Env;
use adanav_sim::follower::{expert_actions, ShortestPathFollower};
use adanav_sim::geodesic::{path_length, GeodesicCache, GeodesicField};
use adanav_sim::housegen::{generate_house, HouseConfig};
use adanav_sim::{House, Pose, Rect, Room, RoomKind, Wall};

fn wall(x0: f64, z0: f64, x1: f64, z1: f64) -> Wall {
    Wall {
        rect: Rect {
            min: [x0, z0],
            max: [x1, z1],
        },
    }
}

/// A 10 x 6 m empty room; with `divider`, a wall at x = 5 from z = 0 to z = 4.5.
fn room(divider: bool) -> House {
    let t = 0.1;
    let mut walls = vec![
        wall(-t, -t, 10.0 + t, 0.0),
        wall(-t, 6.0, 10.0 + t, 6.0 + t),
        wall(-t, 0.0, 0.0, 6.0),
        wall(10.0, 0.0, 10.0 + t, 6.0),
    ];
    if divider {
        walls.push(wall(4.95, 0.0, 5.05, 4.5));
    }
    House {
        seed: 0,
        rooms: vec![Room {
            id: 0,
            kind: RoomKind::LivingRoom,
            rect: Rect {
                min: [0.0, 0.0],
                max: [10.0, 6.0],
            },
        }],
        walls,
        doors: vec![],
        landmarks: vec![],
        bounds: Rect {
            min: [-t, -t],
            max: [10.0 + t, 6.0 + t],
        },
        wall_height: 2.6,
    }
}

fn euclid(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn open_room_geodesic_matches_euclidean_within_1_percent() {
    let h = room(false);
    let goal = [1.0, 0.0, 1.0];
    let f = GeodesicField::new(&h, goal, 0.1);
    let mut worst: f64 = 0.0;
    for &(x, z) in &[(9.0, 5.0), (9.0, 1.0), (5.0, 5.5), (3.3, 4.1), (8.7, 2.9)] {
        let p = [x, 0.0, z];
        let e = euclid(p, goal);
        // `distance` is exact here (line of sight); the raw grid is checked too.
        assert!((f.distance(p) - e).abs() < 1e-9);
        let g = f.grid_distance(p);
        worst = worst.max((g - e).abs() / e);
    }
    assert!(worst < 0.01, "grid relative error {worst}");
    assert!(
        f.distance([-1.0, 0.0, 1.0]).is_infinite(),
        "outside the house"
    );
    // A disc overlapping the wall (where collision sliding can leave an agent) is snapped
    // to the nearest free cell, like habitat's navmesh snapping, not given infinity.
    let d = f.distance([0.05, 0.0, 1.0]);
    assert!(d.is_finite(), "snapped point: {d}");
    assert!(
        (d - 0.95).abs() < 0.1,
        "free cell about 0.9 m away plus the gap: {d}"
    );
}

#[test]
fn geodesic_around_a_wall_is_longer_and_close_to_exact() {
    let h = room(true);
    let r = 0.1;
    let goal = [3.0, 0.0, 1.0];
    let f = GeodesicField::new(&h, goal, r);
    let p = [7.0, 0.0, 1.0];
    // Exact: around the inflated wall end (corners at x = 4.85 / 5.15, z = 4.6) with a
    // rounded corner; the polygonal bound uses the two inflated corners.
    let c1 = [4.95 - r, 0.0, 4.5 + r];
    let c2 = [5.05 + r, 0.0, 4.5 + r];
    let upper = euclid(p, c2) + euclid(c2, c1) + euclid(c1, goal);
    let d = f.distance(p);
    assert!(d > euclid(p, goal) + 4.0, "{d}");
    assert!(
        d <= upper * 1.01 && d >= upper * 0.97,
        "geodesic {d} vs polygonal {upper}"
    );
    // A disc wedged into the divider's margin on the far side snaps to its own side: the
    // distance still goes around the wall, never through it.
    let wedged = [4.87, 0.0, 1.0];
    let g = GeodesicField::new(&h, [7.0, 0.0, 1.0], r);
    let dw = g.distance(wedged);
    assert!(
        dw.is_finite() && dw > euclid(wedged, [7.0, 0.0, 1.0]) + 4.0,
        "{dw}"
    );
    let path = f.shortest_path(p);
    let len = path_length(&path);
    assert!((len - d).abs() / d < 0.02, "path {len} vs field {d}");
    let col = Collider::new(&h, r);
    for w in path.windows(2) {
        assert!(col.segment_free([w[0][0], w[0][2]], [w[1][0], w[1][2]]));
    }
    // Continuity: nearby points have nearby distances.
    let q = [7.01, 0.0, 1.0];
    assert!((f.distance(q) - d).abs() < 0.03);
}

#[test]
fn cache_builds_each_goal_once() {
    let h = generate_house(5, &HouseConfig::default());
    let c = h.rooms[0].rect.center();
    let cache = GeodesicCache::default();
    let a = cache.get(&h, [c[0], 0.0, c[1]], 0.1);
    let b = cache.get(&h, [c[0], 0.0, c[1]], 0.1);
    assert!(Arc::ptr_eq(&a, &b));
    assert_eq!(cache.len(), 1);
}

#[test]
fn follower_reaches_goals_with_near_geodesic_paths() {
    let cfg = AgentConfig::default();
    let mut ratios = Vec::new();
    for seed in 0..6u64 {
        let h = Arc::new(generate_house(seed, &HouseConfig::default()));
        let n = h.rooms.len();
        let (a, b) = (h.rooms[0].rect.center(), h.rooms[n - 1].rect.center());
        let col = Collider::new(&h, cfg.radius);
        if !col.is_free(a) || !col.is_free(b) {
            continue;
        }
        let goal = [b[0], 0.0, b[1]];
        let field = Arc::new(GeodesicField::new(&h, goal, cfg.radius));
        let start = Pose {
            position: [a[0], 0.0, a[1]],
            heading: 0.3,
        };
        let d0 = field.distance(start.position);
        assert!(d0.is_finite(), "seed {seed}: unreachable");
        let mut env = Env::new(h.clone(), cfg, start).unwrap();
        let mut fol = ShortestPathFollower::new(field.clone(), cfg.turn_angle(), 0.25);
        let roll = expert_actions(&mut env, &mut fol).unwrap();
        assert!(roll.reached, "seed {seed}: not reached");
        let len = roll.path_length();
        eprintln!(
            "seed {seed}: geodesic {d0:.2} follower {len:.2} actions {} collisions {}",
            roll.actions.len(),
            roll.collisions
        );
        ratios.push(len / d0);
    }
    assert!(ratios.len() >= 3);
    for r in &ratios {
        // Within 4 %: heading error <= 7.5 deg costs < 1 %, stopping 0.25 m short saves some.
        assert!(*r < 1.04 && *r > 0.9, "{ratios:?}");
    }
}
