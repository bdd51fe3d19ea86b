//! Furniture for generated houses: each room kind gets the landmarks it is known by (bed and
//! wardrobe in bedrooms, fridge / counter / sink in kitchens, sofa and tv in living rooms,
//! toilet / sink / bathtub in bathrooms, desk / shelf / chair in offices, table and chairs
//! in dining rooms; plants and lamps anywhere) in colour variants.
//!
//! Items stand against a wall, in a corner or (tables) in the middle. A candidate is kept
//! only if it stays out of every doorway's approach zone and the room stays connected: on a
//! 0.1 m raster, every door's entry cell must be reachable from every other for a disc of
//! `HouseConfig::clearance_radius`, and at least 85 % of the free floor must be in that one
//! component, so furniture never walls off part of a room.

use rand::seq::{IndexedRandom, SliceRandom};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::collision::Shape;
use crate::house::{ColorName, Footprint, House, Landmark, LandmarkCategory, Rect, RoomKind};
use crate::house_config::HouseConfig;

use ColorName as C;
use LandmarkCategory as L;

/// Where an item goes.
#[derive(Clone, Copy, PartialEq)]
enum Place {
    /// Back against a wall; size is (along the wall, depth).
    Wall,
    /// A circle in or near a corner; size.0 is the radius.
    Corner,
    /// A table in the middle, with chairs around it.
    Center,
}

struct Spec {
    cat: LandmarkCategory,
    place: Place,
    along: [f64; 2],
    depth: [f64; 2],
    height: f64,
    colors: &'static [ColorName],
}

fn spec(cat: LandmarkCategory) -> Spec {
    let s = |place, along, depth, height, colors| Spec {
        cat,
        place,
        along,
        depth,
        height,
        colors,
    };
    match cat {
        L::Bed => s(
            Place::Wall,
            [1.4, 1.8],
            [1.9, 2.1],
            0.55,
            &[
                C::White,
                C::Blue,
                C::Red,
                C::Green,
                C::Gray,
                C::Purple,
                C::Yellow,
            ],
        ),
        L::Wardrobe => s(
            Place::Wall,
            [1.0, 1.6],
            [0.55, 0.65],
            2.0,
            &[C::Brown, C::White, C::Black, C::Gray],
        ),
        L::Fridge => s(
            Place::Wall,
            [0.7, 0.8],
            [0.65, 0.7],
            1.8,
            &[C::White, C::Gray, C::Black, C::Red],
        ),
        L::Counter => s(
            Place::Wall,
            [1.6, 2.4],
            [0.6, 0.6],
            0.9,
            &[C::White, C::Brown, C::Gray, C::Black],
        ),
        L::Sink => s(
            Place::Wall,
            [0.6, 0.8],
            [0.45, 0.5],
            0.85,
            &[C::White, C::Gray],
        ),
        L::Sofa => s(
            Place::Wall,
            [1.8, 2.3],
            [0.85, 0.95],
            0.8,
            &[
                C::Red,
                C::Blue,
                C::Green,
                C::Gray,
                C::Brown,
                C::Yellow,
                C::Orange,
                C::Purple,
                C::Black,
            ],
        ),
        L::Tv => s(
            Place::Wall,
            [1.0, 1.4],
            [0.3, 0.4],
            1.2,
            &[C::Black, C::Gray],
        ),
        L::Bathtub => s(
            Place::Wall,
            [1.5, 1.7],
            [0.7, 0.8],
            0.55,
            &[C::White, C::Blue],
        ),
        L::Toilet => s(Place::Wall, [0.45, 0.5], [0.6, 0.7], 0.75, &[C::White]),
        L::Desk => s(
            Place::Wall,
            [1.2, 1.6],
            [0.6, 0.7],
            0.75,
            &[C::Brown, C::White, C::Black, C::Gray],
        ),
        L::Shelf => s(
            Place::Wall,
            [0.8, 1.4],
            [0.3, 0.4],
            1.8,
            &[C::Brown, C::White, C::Black, C::Blue, C::Red],
        ),
        L::Table => s(
            Place::Center,
            [1.2, 1.8],
            [0.8, 1.0],
            0.75,
            &[C::Brown, C::White, C::Black],
        ),
        L::Chair => s(
            Place::Wall,
            [0.45, 0.45],
            [0.45, 0.45],
            0.9,
            &[C::Brown, C::Black, C::White, C::Red],
        ),
        L::Plant => s(
            Place::Corner,
            [0.2, 0.3],
            [0.0, 0.0],
            1.2,
            &[C::Green, C::Yellow, C::Red, C::Purple, C::Orange],
        ),
        L::Lamp => s(
            Place::Corner,
            [0.18, 0.22],
            [0.0, 0.0],
            1.6,
            &[C::Yellow, C::White, C::Orange, C::Black],
        ),
    }
}

/// `(category, probability)` of each item a room kind gets, in placement order.
fn inventory(kind: RoomKind) -> &'static [(LandmarkCategory, f64)] {
    match kind {
        RoomKind::Bedroom => &[
            (L::Bed, 1.0),
            (L::Wardrobe, 0.8),
            (L::Lamp, 0.5),
            (L::Plant, 0.3),
            (L::Desk, 0.25),
        ],
        RoomKind::Kitchen => &[
            (L::Fridge, 1.0),
            (L::Counter, 1.0),
            (L::Sink, 0.8),
            (L::Table, 0.35),
            (L::Plant, 0.3),
        ],
        RoomKind::LivingRoom => &[
            (L::Sofa, 1.0),
            (L::Tv, 1.0),
            (L::Shelf, 0.5),
            (L::Lamp, 0.6),
            (L::Plant, 0.6),
            (L::Table, 0.4),
        ],
        RoomKind::Bathroom => &[
            (L::Toilet, 1.0),
            (L::Sink, 1.0),
            (L::Bathtub, 0.8),
            (L::Plant, 0.2),
        ],
        RoomKind::Hallway => &[(L::Plant, 0.6), (L::Shelf, 0.4), (L::Lamp, 0.4)],
        RoomKind::Office => &[
            (L::Desk, 1.0),
            (L::Shelf, 1.0),
            (L::Chair, 0.8),
            (L::Lamp, 0.4),
            (L::Plant, 0.4),
        ],
        RoomKind::DiningRoom => &[
            (L::Table, 1.0),
            (L::Shelf, 0.5),
            (L::Plant, 0.5),
            (L::Lamp, 0.3),
        ],
        RoomKind::Laundry => &[
            (L::Sink, 1.0),
            (L::Shelf, 1.0),
            (L::Counter, 0.6),
            (L::Plant, 0.2),
        ],
    }
}

fn overlaps(a: &Rect, b: &Rect, gap: f64) -> bool {
    a.min[0] < b.max[0] + gap
        && b.min[0] < a.max[0] + gap
        && a.min[1] < b.max[1] + gap
        && b.min[1] < a.max[1] + gap
}

fn bbox(fp: &Footprint) -> Rect {
    Shape::of(fp).bbox()
}

/// Zones in front of each door of `room` (inside it) that furniture must leave empty.
fn door_zones(house: &House, room: usize) -> Vec<(Rect, [f64; 2])> {
    let r = house.rooms[room].rect;
    house
        .doors
        .iter()
        .filter(|d| d.rooms.contains(&room))
        .map(|d| {
            let mut z = d.rect;
            let along = if d.rect.size()[0] > d.rect.size()[1] {
                0
            } else {
                1
            };
            let across = 1 - along;
            z.min[along] -= 0.25;
            z.max[along] += 0.25;
            // Which side of the wall the room is on.
            let c = d.rect.center();
            let entry_at;
            if r.center()[across] > c[across] {
                z.max[across] = r.min[across] + 1.0;
                entry_at = r.min[across] + 0.3;
            } else {
                z.min[across] = r.max[across] - 1.0;
                entry_at = r.max[across] - 0.3;
            }
            let mut entry = c;
            entry[across] = entry_at;
            (z, entry)
        })
        .collect()
}

/// Whether the room stays connected for a disc of `radius` with `items` in it.
fn connected(room: &Rect, items: &[Footprint], entries: &[[f64; 2]], radius: f64) -> bool {
    const H: f64 = 0.1;
    let nx = (room.size()[0] / H).floor() as usize;
    let nz = (room.size()[1] / H).floor() as usize;
    if nx == 0 || nz == 0 {
        return false;
    }
    let shapes: Vec<Shape> = items.iter().map(Shape::of).collect();
    let pos = |i: usize, j: usize| {
        [
            room.min[0] + (i as f64 + 0.5) * H,
            room.min[1] + (j as f64 + 0.5) * H,
        ]
    };
    let mut free = vec![false; nx * nz];
    for j in 0..nz {
        for i in 0..nx {
            let p = pos(i, j);
            let wall = (p[0] - room.min[0])
                .min(room.max[0] - p[0])
                .min(p[1] - room.min[1])
                .min(room.max[1] - p[1]);
            free[j * nx + i] = wall >= radius && shapes.iter().all(|s| s.distance(p) >= radius);
        }
    }
    let total = free.iter().filter(|&&f| f).count();
    let cell = |p: [f64; 2]| {
        let i = (((p[0] - room.min[0]) / H) as usize).min(nx - 1);
        let j = (((p[1] - room.min[1]) / H) as usize).min(nz - 1);
        j * nx + i
    };
    let start = match entries.first() {
        Some(&e) => cell(e),
        None => match free.iter().position(|&f| f) {
            Some(s) => s,
            None => return false,
        },
    };
    if !free[start] {
        return false;
    }
    let mut seen = vec![false; nx * nz];
    let mut stack = vec![start];
    seen[start] = true;
    let mut count = 0;
    while let Some(c) = stack.pop() {
        count += 1;
        let (i, j) = (c % nx, c / nx);
        let mut push = |n: usize| {
            if free[n] && !seen[n] {
                seen[n] = true;
                stack.push(n);
            }
        };
        if i > 0 {
            push(c - 1);
        }
        if i + 1 < nx {
            push(c + 1);
        }
        if j > 0 {
            push(c - nx);
        }
        if j + 1 < nz {
            push(c + nx);
        }
    }
    entries.iter().all(|&e| seen[cell(e)]) && count * 100 >= total * 85
}

/// A wall-backed rectangle of `along x depth` on a random wall of `room`.
fn wall_rect(rng: &mut ChaCha8Rng, room: &Rect, along: f64, depth: f64) -> Option<Rect> {
    let side = rng.random_range(0..4usize);
    let gap = 0.02;
    let axis_along = if side < 2 { 0 } else { 1 };
    let (lo, hi) = (
        room.min[axis_along] + 0.05,
        room.max[axis_along] - 0.05 - along,
    );
    if hi <= lo {
        return None;
    }
    let a = rng.random_range(lo..=hi);
    let across = 1 - axis_along;
    let mut r = Rect {
        min: [0.0; 2],
        max: [0.0; 2],
    };
    r.min[axis_along] = a;
    r.max[axis_along] = a + along;
    if side % 2 == 0 {
        r.min[across] = room.min[across] + gap;
        r.max[across] = room.min[across] + gap + depth;
    } else {
        r.max[across] = room.max[across] - gap;
        r.min[across] = room.max[across] - gap - depth;
    }
    (r.size()[across] < room.size()[across] - 0.5).then_some(r)
}

/// The footprints of one placement attempt (a table comes with its chairs).
fn candidate(
    rng: &mut ChaCha8Rng,
    room: &Rect,
    sp: &Spec,
) -> Option<Vec<(LandmarkCategory, Footprint)>> {
    let along = rng.random_range(sp.along[0]..=sp.along[1]);
    let depth = rng.random_range(sp.depth[0]..=sp.depth[1].max(sp.depth[0]));
    match sp.place {
        Place::Wall => {
            wall_rect(rng, room, along, depth).map(|r| vec![(sp.cat, Footprint::Rect(r))])
        }
        Place::Corner => {
            let radius = along;
            let inset = radius + 0.05;
            let cx = if rng.random_bool(0.5) {
                room.min[0] + inset
            } else {
                room.max[0] - inset
            };
            let cz = if rng.random_bool(0.5) {
                room.min[1] + inset
            } else {
                room.max[1] - inset
            };
            // Sometimes slide it along a wall away from the corner.
            let (cx, cz) = if rng.random_bool(0.4) {
                (
                    rng.random_range(
                        room.min[0] + inset..=(room.max[0] - inset).max(room.min[0] + inset),
                    ),
                    cz,
                )
            } else {
                (cx, cz)
            };
            Some(vec![(
                sp.cat,
                Footprint::Circle {
                    center: [cx, cz],
                    radius,
                },
            )])
        }
        Place::Center => {
            let (w, d) = if room.size()[0] >= room.size()[1] {
                (along, depth)
            } else {
                (depth, along)
            };
            let m = 0.9; // room for chairs and a passage around the table
            let (x0, x1) = (room.min[0] + m + w / 2.0, room.max[0] - m - w / 2.0);
            let (z0, z1) = (room.min[1] + m + d / 2.0, room.max[1] - m - d / 2.0);
            if x1 < x0 || z1 < z0 {
                return None;
            }
            let c = [rng.random_range(x0..=x1), rng.random_range(z0..=z1)];
            let table = Rect {
                min: [c[0] - w / 2.0, c[1] - d / 2.0],
                max: [c[0] + w / 2.0, c[1] + d / 2.0],
            };
            let mut out = vec![(sp.cat, Footprint::Rect(table))];
            // Two chairs on each long side.
            let long = if w >= d { 0 } else { 1 };
            let short = 1 - long;
            for side in [-1.0, 1.0] {
                for frac in [0.28, 0.72] {
                    let mut cc = [0.0; 2];
                    cc[long] = table.min[long] + frac * table.size()[long];
                    cc[short] = c[short] + side * (table.size()[short] / 2.0 + 0.3);
                    out.push((
                        L::Chair,
                        Footprint::Rect(Rect {
                            min: [cc[0] - 0.22, cc[1] - 0.22],
                            max: [cc[0] + 0.22, cc[1] + 0.22],
                        }),
                    ));
                }
            }
            Some(out)
        }
    }
}

fn pick_color(
    rng: &mut ChaCha8Rng,
    sp: &Spec,
    used: &[(LandmarkCategory, ColorName)],
) -> ColorName {
    // Prefer a colour not yet used by this category in the house, so "the red sofa" is unique.
    let mut palette: Vec<ColorName> = sp.colors.to_vec();
    palette.shuffle(rng);
    palette
        .iter()
        .copied()
        .find(|c| !used.contains(&(sp.cat, *c)))
        .unwrap_or(palette[0])
}

/// Furnish every room of `house` (walls and doors already in place).
pub(crate) fn furnish(rng: &mut ChaCha8Rng, cfg: &HouseConfig, house: &House) -> Vec<Landmark> {
    let mut out: Vec<Landmark> = Vec::new();
    let mut used: Vec<(LandmarkCategory, ColorName)> = Vec::new();
    for room in &house.rooms {
        let zones = door_zones(house, room.id);
        let entries: Vec<[f64; 2]> = zones.iter().map(|z| z.1).collect();
        let mut placed: Vec<Footprint> = Vec::new();
        for &(cat, prob) in inventory(room.kind) {
            if !rng.random_bool(prob) {
                continue;
            }
            let sp = spec(cat);
            for _attempt in 0..25 {
                let Some(group) = candidate(rng, &room.rect, &sp) else {
                    continue;
                };
                let ok = group.iter().all(|(_, fp)| {
                    let b = bbox(fp);
                    let inside = b.min[0] >= room.rect.min[0]
                        && b.min[1] >= room.rect.min[1]
                        && b.max[0] <= room.rect.max[0]
                        && b.max[1] <= room.rect.max[1];
                    inside
                        && zones.iter().all(|z| !overlaps(&b, &z.0, 0.0))
                        && placed.iter().all(|q| !overlaps(&b, &bbox(q), 0.05))
                });
                if !ok {
                    continue;
                }
                let mut trial = placed.clone();
                trial.extend(group.iter().map(|g| g.1));
                if !connected(&room.rect, &trial, &entries, cfg.clearance_radius) {
                    continue;
                }
                let color = pick_color(rng, &sp, &used);
                // Chairs of one table share a colour (a set), unlike other items.
                let chair_color = *spec(L::Chair).colors.choose(rng).unwrap_or(&C::Brown);
                for (c, fp) in group {
                    let (color, height) = if c == sp.cat {
                        (color, sp.height)
                    } else {
                        (chair_color, spec(c).height)
                    };
                    used.push((c, color));
                    out.push(Landmark {
                        id: out.len(),
                        category: c,
                        color,
                        room: room.id,
                        footprint: fp,
                        height,
                    });
                }
                placed = trial;
                break;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::housegen::generate_house;

    #[test]
    fn rooms_get_their_furniture_and_stay_connected() {
        let cfg = HouseConfig::default();
        let mut beds = 0;
        for seed in 0..10 {
            let h = generate_house(seed, &cfg);
            for l in &h.landmarks {
                let b = bbox(&l.footprint);
                let r = h.rooms[l.room].rect;
                assert!(
                    b.min[0] >= r.min[0] && b.max[1] <= r.max[1],
                    "{l:?} outside {r:?}"
                );
                if l.category == L::Bed {
                    beds += 1;
                    assert_eq!(h.rooms[l.room].kind, RoomKind::Bedroom);
                }
            }
            for room in &h.rooms {
                let fps: Vec<Footprint> = h
                    .landmarks
                    .iter()
                    .filter(|l| l.room == room.id)
                    .map(|l| l.footprint)
                    .collect();
                let entries: Vec<[f64; 2]> = door_zones(&h, room.id).iter().map(|z| z.1).collect();
                assert!(
                    connected(&room.rect, &fps, &entries, cfg.clearance_radius),
                    "seed {seed} room {}",
                    room.id
                );
            }
        }
        assert!(beds >= 5, "{beds}");
    }
}
