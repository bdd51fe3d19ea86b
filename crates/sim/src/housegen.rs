//! Seeded procedural houses: a rectangle-ish footprint tiled into 4-10 typed rooms by
//! binary space partitioning (optionally around a central hallway), walls on every cell
//! boundary, doorways along a random spanning tree of the room adjacency graph plus a few
//! extra doors (so every room is reachable and some loops exist), then furniture
//! ([`crate::furnish`]).
//!
//! The layout follows the usual BSP floor-plan recipe of procedural-house generators
//! (e.g. ProcTHOR's "split the largest room" step), simplified to axis-aligned rooms so the
//! collision and rendering geometry stays exact. Same seed and config give the same house.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::house::{Door, House, Rect, Room, RoomKind, Wall};

pub use crate::house_config::HouseConfig;

/// A boundary piece between two cells (or a cell and the outside) on one grid line.
#[derive(Debug, Clone, Copy)]
struct Piece {
    /// 0: the line is `x = at` (piece runs along z); 1: the line is `z = at`.
    axis: usize,
    at: f64,
    lo: f64,
    hi: f64,
    rooms: [Option<usize>; 2],
}

fn rng_for(seed: u64) -> ChaCha8Rng {
    // Domain-separate house RNGs from other consumers of the same seed.
    ChaCha8Rng::seed_from_u64(seed ^ 0x486f_7573_6547_656e)
}

/// Generate the house of `seed`. Deterministic: the same `(seed, cfg)` gives the same house.
/// `cfg` is assumed valid ([`HouseConfig::validate`]); out-of-range values are clamped.
pub fn generate_house(seed: u64, cfg: &HouseConfig) -> House {
    let mut rng = rng_for(seed);
    let n_rooms = rng.random_range(cfg.min_rooms..=cfg.max_rooms.max(cfg.min_rooms));
    let t = rng.random_range(cfg.wall_thickness[0]..=cfg.wall_thickness[1]);
    let area = n_rooms as f64 * cfg.room_area * rng.random_range(0.8..1.2);
    let aspect = rng.random_range(1.0..1.6);
    let side = cfg.min_room_side;
    let w = (area * aspect).sqrt().max(2.0 * side);
    let d = (area / w).max(2.0 * side);
    let (cells, hallway) = partition(&mut rng, cfg, w, d, n_rooms);
    let kinds = assign_kinds(&mut rng, &cells, hallway);
    let pieces = boundary_pieces(&cells, w, d);
    let doors_on = choose_doors(&mut rng, cfg, &pieces, cells.len(), t);
    let mut walls = Vec::new();
    let mut doors = Vec::new();
    for (p, door) in pieces.iter().zip(&doors_on) {
        let span = |lo: f64, hi: f64| -> Rect {
            if p.axis == 0 {
                Rect {
                    min: [p.at - t / 2.0, lo],
                    max: [p.at + t / 2.0, hi],
                }
            } else {
                Rect {
                    min: [lo, p.at - t / 2.0],
                    max: [hi, p.at + t / 2.0],
                }
            }
        };
        // Walls overlap by half a thickness at both ends so corners close.
        let (a, b) = (p.lo - t / 2.0, p.hi + t / 2.0);
        match door {
            Some((d0, d1)) => {
                walls.push(Wall { rect: span(a, *d0) });
                walls.push(Wall { rect: span(*d1, b) });
                let rooms = [p.rooms[0].unwrap_or(0), p.rooms[1].unwrap_or(0)];
                doors.push(Door {
                    rect: span(*d0, *d1),
                    rooms,
                });
            }
            None => walls.push(Wall { rect: span(a, b) }),
        }
    }
    let rooms: Vec<Room> = cells
        .iter()
        .zip(&kinds)
        .enumerate()
        .map(|(id, (c, &kind))| Room {
            id,
            kind,
            rect: Rect {
                min: [c.min[0] + t / 2.0, c.min[1] + t / 2.0],
                max: [c.max[0] - t / 2.0, c.max[1] - t / 2.0],
            },
        })
        .collect();
    let mut house = House {
        seed,
        rooms,
        walls,
        doors,
        landmarks: Vec::new(),
        bounds: Rect {
            min: [-t / 2.0, -t / 2.0],
            max: [w + t / 2.0, d + t / 2.0],
        },
        wall_height: cfg.wall_height,
    };
    house.landmarks = crate::furnish::furnish(&mut rng, cfg, &house);
    house
}

/// Split `[0, w] x [0, d]` into `n` cells; returns the cells and the hallway cell, if any.
fn partition(
    rng: &mut ChaCha8Rng,
    cfg: &HouseConfig,
    w: f64,
    d: f64,
    n: usize,
) -> (Vec<Rect>, Option<usize>) {
    let side = cfg.min_room_side;
    let mut cells = Vec::new();
    let mut hallway = None;
    let hw = rng.random_range(cfg.hallway_width[0]..=cfg.hallway_width[1]);
    let want_hall = n >= 5 && rng.random_bool(cfg.hallway_prob);
    // A hallway runs along the long axis, through the middle, with rooms on both sides.
    let long_x = w >= d;
    let short = if long_x { d } else { w };
    if want_hall && short >= 2.0 * side + hw {
        let a = rng.random_range(side..=(short - side - hw));
        let strips = [(0.0, a), (a, a + hw), (a + hw, short)];
        for (i, &(s0, s1)) in strips.iter().enumerate() {
            let r = if long_x {
                Rect {
                    min: [0.0, s0],
                    max: [w, s1],
                }
            } else {
                Rect {
                    min: [s0, 0.0],
                    max: [s1, d],
                }
            };
            if i == 1 {
                hallway = Some(cells.len());
            }
            cells.push(r);
        }
    } else {
        cells.push(Rect {
            min: [0.0, 0.0],
            max: [w, d],
        });
    }
    while cells.len() < n {
        // Split the largest splittable cell across its longer side.
        let pick = cells
            .iter()
            .enumerate()
            .filter(|(i, c)| Some(*i) != hallway && c.size()[0].max(c.size()[1]) >= 2.0 * side)
            .max_by(|a, b| {
                let (sa, sb) = (a.1.size(), b.1.size());
                (sa[0] * sa[1]).total_cmp(&(sb[0] * sb[1]))
            })
            .map(|(i, _)| i);
        let Some(i) = pick else { break };
        let c = cells[i];
        let s = c.size();
        let axis = if s[0] >= s[1] { 0 } else { 1 };
        let (lo, hi) = (c.min[axis], c.max[axis]);
        let f0 = (side / (hi - lo)).max(0.35);
        let f1 = 1.0 - f0;
        let f = if f1 > f0 {
            rng.random_range(f0..=f1)
        } else {
            0.5
        };
        let cut = lo + f * (hi - lo);
        let mut a = c;
        let mut b = c;
        a.max[axis] = cut;
        b.min[axis] = cut;
        cells[i] = a;
        cells.push(b);
    }
    (cells, hallway)
}

fn assign_kinds(rng: &mut ChaCha8Rng, cells: &[Rect], hallway: Option<usize>) -> Vec<RoomKind> {
    let mut kinds = vec![RoomKind::Bedroom; cells.len()];
    let area = |c: &Rect| c.size()[0] * c.size()[1];
    let mut order: Vec<usize> = (0..cells.len()).filter(|&i| Some(i) != hallway).collect();
    if let Some(h) = hallway {
        kinds[h] = RoomKind::Hallway;
    }
    // Largest first; ties broken by index so the order is deterministic.
    order.sort_by(|&a, &b| area(&cells[b]).total_cmp(&area(&cells[a])).then(a.cmp(&b)));
    let mut rest = vec![
        RoomKind::Office,
        RoomKind::DiningRoom,
        RoomKind::Bedroom,
        RoomKind::Laundry,
        RoomKind::Bathroom,
        RoomKind::Office,
        RoomKind::Bedroom,
    ];
    rest.shuffle(rng);
    let mut seq = vec![RoomKind::LivingRoom, RoomKind::Kitchen, RoomKind::Bedroom];
    seq.extend(rest);
    let n = order.len();
    for (rank, &i) in order.iter().enumerate() {
        kinds[i] = if rank + 1 == n && n >= 3 {
            // The smallest room is a bathroom, as in most floor plans.
            RoomKind::Bathroom
        } else {
            seq[rank % seq.len()]
        };
    }
    kinds
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

/// Every boundary piece of the tiling, each shared piece once.
fn boundary_pieces(cells: &[Rect], w: f64, d: f64) -> Vec<Piece> {
    let mut out = Vec::new();
    for (i, c) in cells.iter().enumerate() {
        for axis in 0..2 {
            let other = 1 - axis;
            for at in [c.min[axis], c.max[axis]] {
                let (lo, hi) = (c.min[other], c.max[other]);
                let mut covered: Vec<(f64, f64, usize)> = Vec::new();
                for (j, e) in cells.iter().enumerate() {
                    if j == i {
                        continue;
                    }
                    let touches = (close(at, c.max[axis]) && close(e.min[axis], at))
                        || (close(at, c.min[axis]) && close(e.max[axis], at));
                    if !touches {
                        continue;
                    }
                    let (a, b) = (lo.max(e.min[other]), hi.min(e.max[other]));
                    if b - a > 1e-9 {
                        covered.push((a, b, j));
                    }
                }
                covered.sort_by(|x, y| x.0.total_cmp(&y.0));
                for &(a, b, j) in &covered {
                    if i < j {
                        out.push(Piece {
                            axis,
                            at,
                            lo: a,
                            hi: b,
                            rooms: [Some(i), Some(j)],
                        });
                    }
                }
                let on_border =
                    close(at, 0.0) || (axis == 0 && close(at, w)) || (axis == 1 && close(at, d));
                if on_border && covered.is_empty() {
                    out.push(Piece {
                        axis,
                        at,
                        lo,
                        hi,
                        rooms: [Some(i), None],
                    });
                }
            }
        }
    }
    out
}

/// For each piece, the door gap `(lo, hi)` along it, if it gets a door.
fn choose_doors(
    rng: &mut ChaCha8Rng,
    cfg: &HouseConfig,
    pieces: &[Piece],
    n_rooms: usize,
    t: f64,
) -> Vec<Option<(f64, f64)>> {
    let margin = 0.3 + t;
    let fits = |p: &Piece| p.rooms[1].is_some() && p.hi - p.lo >= cfg.door_width[1] + 2.0 * margin;
    let mut candidates: Vec<usize> = (0..pieces.len()).filter(|&i| fits(&pieces[i])).collect();
    candidates.shuffle(rng);
    // Randomised Kruskal: a spanning tree joins every room; BSP tilings are connected.
    let mut parent: Vec<usize> = (0..n_rooms).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    let mut with_door = vec![false; pieces.len()];
    let mut extra = Vec::new();
    for &i in &candidates {
        let [Some(a), Some(b)] = pieces[i].rooms else {
            continue;
        };
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra] = rb;
            with_door[i] = true;
        } else {
            extra.push(i);
        }
    }
    for i in extra {
        if rng.random_bool(cfg.extra_door_prob) {
            with_door[i] = true;
        }
    }
    pieces
        .iter()
        .zip(with_door)
        .map(|(p, on)| {
            if !on {
                return None;
            }
            let width = rng.random_range(cfg.door_width[0]..=cfg.door_width[1]);
            let lo = p.lo + margin;
            let hi = p.hi - margin - width;
            let start = if hi > lo {
                rng.random_range(lo..=hi)
            } else {
                lo
            };
            Some((start, start + width))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_house_and_sizes_in_range() {
        let cfg = HouseConfig::default();
        for seed in 0..20 {
            let h = generate_house(seed, &cfg);
            assert_eq!(h, generate_house(seed, &cfg));
            assert!((4..=10).contains(&h.rooms.len()), "{}", h.rooms.len());
            assert!(h.doors.len() + 1 >= h.rooms.len());
            for d in &h.doors {
                let s = d.rect.size();
                let width = s[0].max(s[1]);
                assert!((0.9 - 1e-9..=1.2 + 1e-9).contains(&width), "{width}");
            }
        }
        assert_ne!(generate_house(1, &cfg), generate_house(2, &cfg));
    }
}
