//! Geodesic distance to a goal over the free space of the agent's disc, and shortest paths.
//!
//! Habitat answers `geodesic_distance` with a navmesh path search. We search a 0.05 m grid
//! of the floor plan whose cells are free when the agent's disc fits there (exact geometry
//! from [`crate::collision`]) with Lazy Theta* (Nash, Daniel, Koenig, "Lazy Theta*:
//! Any-Angle Path Planning and Path Length Analysis in 3D", AAAI 2010): a Dijkstra front in
//! which every cell keeps an any-angle parent, so distances are lengths of real straight-leg
//! paths (exact swept-disc line-of-sight tests), not 4/8-connected staircase lengths
//! (which overestimate straight lines by up to 8 %). Every cell in sight of the goal gets
//! its exact Euclidean distance.
//!
//! [`GeodesicField::distance`] is exact (Euclidean) when the query point sees the goal, and
//! otherwise goes through the best visible parent of the surrounding cells, so it varies
//! continuously with the position up to the small any-angle error at corners.
//! `distance` is `f64::INFINITY` outside free space and where the goal cannot be reached.
//! [`GeodesicField::shortest_path`] follows the parent chain: a few straight legs
//! whose corners are cells next to obstacle corners. [`GeodesicCache`] builds one field per (scene, goal) once and shares
//! it between threads.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::sync::{Arc, Mutex};

use crate::collision::Collider;
use crate::house::House;

/// Grid cell size in metres used by [`GeodesicField::new`].
pub const DEFAULT_CELL: f64 = 0.05;

/// How far [`GeodesicField::distance`] looks for a reachable cell from a point off the
/// free grid, metres; farther points stay at infinity. Collision sliding can wedge the disc
/// into slots between an obstacle and a wall that are one grid cell wide and cut off from
/// the marched grid (an evaluation episode ended 0.5 m from the nearest reachable cell).
pub const SNAP_RADIUS: f64 = 1.0;

/// Parent id of cells whose parent is the source point itself.
const SOURCE: u32 = u32::MAX;

/// The geodesic distance field of one goal in one house.
#[derive(Debug, Clone)]
pub struct GeodesicField {
    goal: [f64; 3],
    /// The free point the marching starts from: the goal, or the nearest free point to it.
    source: [f64; 2],
    /// Distance from the goal to `source` (0 when the goal is free).
    base: f64,
    cell: f64,
    origin: [f64; 2],
    nx: usize,
    nz: usize,
    dist: Vec<f32>,
    /// Cells in direct line of sight of `source`.
    los: Vec<bool>,
    /// Any-angle parent of each cell: another cell or [`SOURCE`].
    parent: Vec<u32>,
    collider: Collider,
}

#[derive(PartialEq)]
struct Item(f64, usize);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on distance; ties by index so the order is deterministic.
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl GeodesicField {
    /// Build the field of `goal` (metres) for an agent of `agent_radius` on a 0.05 m grid.
    pub fn new(house: &House, goal: [f64; 3], agent_radius: f64) -> GeodesicField {
        Self::with_cell(house, goal, agent_radius, DEFAULT_CELL)
    }

    /// Like [`GeodesicField::new`] with a custom cell size in metres.
    pub fn with_cell(house: &House, goal: [f64; 3], agent_radius: f64, cell: f64) -> GeodesicField {
        let collider = Collider::new(house, agent_radius);
        let b = house.bounds;
        let nx = ((b.size()[0] / cell).ceil() as usize).max(1);
        let nz = ((b.size()[1] / cell).ceil() as usize).max(1);
        let mut f = GeodesicField {
            goal,
            source: [goal[0], goal[2]],
            base: 0.0,
            cell,
            origin: b.min,
            nx,
            nz,
            dist: vec![f32::INFINITY; nx * nz],
            los: vec![false; nx * nz],
            parent: vec![SOURCE; nx * nz],
            collider,
        };
        let free: Vec<bool> = (0..nx * nz)
            .map(|c| f.collider.is_free(f.center(c)))
            .collect();
        let g = [goal[0], goal[2]];
        if !goal.iter().all(|v| v.is_finite()) {
            return f;
        }
        if !f.collider.is_free(g) {
            // Snap to the nearest free cell centre within 0.5 m, as Habitat snaps goals to
            // the navmesh.
            let best = (0..nx * nz)
                .filter(|&c| free[c])
                .map(|c| (dist2(f.center(c), g), c))
                .filter(|(d, _)| *d <= 0.5)
                .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            match best {
                Some((d, c)) => {
                    f.source = f.center(c);
                    f.base = d;
                }
                None => return f,
            }
        }
        f.march(&free);
        f
    }

    fn center(&self, c: usize) -> [f64; 2] {
        let (i, j) = (c % self.nx, c / self.nx);
        [
            self.origin[0] + (i as f64 + 0.5) * self.cell,
            self.origin[1] + (j as f64 + 0.5) * self.cell,
        ]
    }

    fn cell_index(&self, p: [f64; 2]) -> Option<usize> {
        let i = ((p[0] - self.origin[0]) / self.cell).floor();
        let j = ((p[1] - self.origin[1]) / self.cell).floor();
        if i < 0.0 || j < 0.0 || i >= self.nx as f64 || j >= self.nz as f64 {
            return None;
        }
        Some(j as usize * self.nx + i as usize)
    }

    fn point(&self, node: u32) -> [f64; 2] {
        if node == SOURCE {
            self.source
        } else {
            self.center(node as usize)
        }
    }

    fn value(&self, node: u32) -> f64 {
        if node == SOURCE {
            self.base
        } else {
            self.dist[node as usize] as f64
        }
    }

    /// Lazy Theta* from the source over the 8-connected grid of free cells.
    fn march(&mut self, free: &[bool]) {
        let n = self.nx * self.nz;
        let mut closed = vec![false; n];
        let src = self.source;
        let Some(start) = self.cell_index(src) else {
            return;
        };
        let mut heap = BinaryHeap::new();
        let (si, sj) = ((start % self.nx) as i64, (start / self.nx) as i64);
        for dj in -1..=1 {
            for di in -1..=1 {
                let (i, j) = (si + di, sj + dj);
                if i < 0 || j < 0 || i >= self.nx as i64 || j >= self.nz as i64 {
                    continue;
                }
                let c = j as usize * self.nx + i as usize;
                if free[c] && self.collider.segment_free(src, self.center(c)) {
                    let g = (self.base + dist2(src, self.center(c))) as f32;
                    self.dist[c] = g;
                    self.parent[c] = SOURCE;
                    heap.push(Item(g as f64, c));
                }
            }
        }
        while let Some(Item(u, c)) = heap.pop() {
            if closed[c] || u > self.dist[c] as f64 {
                continue;
            }
            // Lazy Theta*: the parent was assumed visible when `c` was relaxed; verify now
            // and fall back to the best closed neighbour if it is not.
            let par = self.parent[c];
            if !self.collider.segment_free(self.point(par), self.center(c)) {
                let mut best: Option<(f64, usize)> = None;
                for (k, step) in self.neighbours8(c, free) {
                    if closed[k] {
                        let g = self.dist[k] as f64 + step;
                        if best.is_none_or(|b| g < b.0) {
                            best = Some((g, k));
                        }
                    }
                }
                let Some((g, k)) = best else { continue };
                let g = g as f32;
                self.dist[c] = g;
                self.parent[c] = k as u32;
                if (g as f64) > u {
                    // Re-queue with the corrected value to keep the pop order monotone.
                    heap.push(Item(g as f64, c));
                    continue;
                }
            }
            closed[c] = true;
            if self.parent[c] == SOURCE {
                self.los[c] = true;
            }
            let par = self.parent[c];
            let (pp, pg) = (self.point(par), self.value(par));
            for (m, _) in self.neighbours8(c, free) {
                if closed[m] {
                    continue;
                }
                let g = (pg + dist2(pp, self.center(m))) as f32;
                if g < self.dist[m] {
                    self.dist[m] = g;
                    self.parent[m] = par;
                    heap.push(Item(g as f64, m));
                }
            }
        }
    }

    /// Free 8-neighbours of `c` with the step length; diagonals need both orthogonal cells
    /// free so paths never cut a blocked corner.
    fn neighbours8(&self, c: usize, free: &[bool]) -> Vec<(usize, f64)> {
        let (i, j) = ((c % self.nx) as i64, (c / self.nx) as i64);
        let (nx, nz) = (self.nx as i64, self.nz as i64);
        let idx = |a: i64, b: i64| (b * nx + a) as usize;
        let ok = |a: i64, b: i64| a >= 0 && b >= 0 && a < nx && b < nz && free[idx(a, b)];
        let h = self.cell;
        let mut out = Vec::with_capacity(8);
        for (di, dj) in [
            (-1, 0),
            (1, 0),
            (0, -1),
            (0, 1),
            (-1, -1),
            (1, -1),
            (-1, 1),
            (1, 1),
        ] {
            let (a, b) = (i + di, j + dj);
            if !ok(a, b) {
                continue;
            }
            if di != 0 && dj != 0 {
                if !ok(i + di, j) || !ok(i, j + dj) {
                    continue;
                }
                out.push((idx(a, b), h * std::f64::consts::SQRT_2));
            } else {
                out.push((idx(a, b), h));
            }
        }
        out
    }

    /// Best way from `p` into the field: `(distance, first node)` over the parents (and
    /// cells) of the 2 x 2 cells around `p` that `p` sees, widening to 5 x 5 cells near walls.
    fn entry(&self, p: [f64; 2]) -> Option<(f64, u32)> {
        let fx = (p[0] - self.origin[0]) / self.cell - 0.5;
        let fz = (p[1] - self.origin[1]) / self.cell - 0.5;
        let (i0, j0) = (fx.floor() as i64, fz.floor() as i64);
        for (lo, hi) in [(0, 1), (-2, 3)] {
            let mut best: Option<(f64, u32)> = None;
            for dj in lo..=hi {
                for di in lo..=hi {
                    let (i, j) = (i0 + di, j0 + dj);
                    if i < 0 || j < 0 || i >= self.nx as i64 || j >= self.nz as i64 {
                        continue;
                    }
                    let k = j as usize * self.nx + i as usize;
                    if !self.dist[k].is_finite() {
                        continue;
                    }
                    for node in [self.parent[k], k as u32] {
                        let q = self.point(node);
                        let d = self.value(node) + dist2(p, q);
                        if best.is_none_or(|b| d < b.0) && self.collider.segment_free(p, q) {
                            best = Some((d, node));
                        }
                    }
                }
            }
            if best.is_some() {
                return best;
            }
        }
        None
    }

    /// The goal this field measures distance to.
    pub fn goal(&self) -> [f64; 3] {
        self.goal
    }

    /// Agent radius the free space is inflated by.
    pub fn agent_radius(&self) -> f64 {
        self.collider.radius()
    }

    /// The collider of the house at the agent radius.
    pub fn collider(&self) -> &Collider {
        &self.collider
    }

    /// Grid value of the cell containing `pos` (no line-of-sight shortcut, no
    /// interpolation), for accuracy tests and debugging.
    pub fn grid_distance(&self, pos: [f64; 3]) -> f64 {
        self.cell_index([pos[0], pos[2]])
            .map_or(f64::INFINITY, |c| self.dist[c] as f64)
    }

    /// Geodesic distance in metres from `pos` to the goal on the floor plane;
    /// `f64::INFINITY` when `pos` is not in free space or cannot reach the goal.
    ///
    /// A point off the reachable grid (inside the inflated margin of an obstacle, where
    /// collision sliding can leave the agent, or in a pocket the grid does not connect) is
    /// first snapped to the nearest reachable cell within [`SNAP_RADIUS`], like habitat's
    /// `snap_point` onto the navmesh: its distance is that cell's plus the straight gap.
    pub fn distance(&self, pos: [f64; 3]) -> f64 {
        let p = [pos[0], pos[2]];
        if !pos.iter().all(|v| v.is_finite()) || self.dist.iter().all(|d| !d.is_finite()) {
            return f64::INFINITY;
        }
        if self.collider.is_free(p) {
            if self.collider.segment_free(p, self.source) {
                return self.base + dist2(p, self.source);
            }
            // Any-angle: through the best visible parent of the surrounding cells.
            if let Some(e) = self.entry(p) {
                return e.0;
            }
        }
        self.snapped(p).map_or(f64::INFINITY, |(d, _)| d)
    }

    /// The nearest cell with a finite distance within [`SNAP_RADIUS`] of `p` that a straight
    /// segment reaches without crossing an obstacle: `(its distance + the gap, cell)`.
    fn snapped(&self, p: [f64; 2]) -> Option<(f64, usize)> {
        let r = (SNAP_RADIUS / self.cell).ceil() as i64;
        let i0 = ((p[0] - self.origin[0]) / self.cell).floor() as i64;
        let j0 = ((p[1] - self.origin[1]) / self.cell).floor() as i64;
        let mut best: Option<(f64, f64, usize)> = None;
        for j in (j0 - r)..=(j0 + r) {
            for i in (i0 - r)..=(i0 + r) {
                if i < 0 || j < 0 || i >= self.nx as i64 || j >= self.nz as i64 {
                    continue;
                }
                let k = j as usize * self.nx + i as usize;
                if !self.dist[k].is_finite() {
                    continue;
                }
                let c = self.center(k);
                let gap = dist2(p, c);
                // Never through a wall or an obstacle (a zero-width segment must be clear).
                if gap <= SNAP_RADIUS
                    && best.is_none_or(|b| gap < b.0)
                    && self.collider.segment_free_with(p, c, 1e-6)
                {
                    best = Some((gap, self.dist[k] as f64 + gap, k));
                }
            }
        }
        best.map(|(_, d, k)| (d, k))
    }

    /// Shortest path from `from` to the goal as string-pulled waypoints `[x, y, z]`, starting
    /// at `from` and ending at the goal. Empty when `from` cannot reach the goal.
    pub fn shortest_path(&self, from: [f64; 3]) -> Vec<[f64; 3]> {
        let y = from[1];
        let p = [from[0], from[2]];
        if !self.distance(from).is_finite() {
            return Vec::new();
        }
        let goal_pt = [self.source[0], self.goal[1], self.source[1]];
        let mut out = vec![from];
        if !self.collider.segment_free(p, self.source) {
            let Some((_, mut node)) = self.entry(p) else {
                return Vec::new();
            };
            // Parent chains are strictly shorter toward the source; the guard is a backstop.
            let mut guard = self.nx * self.nz;
            while node != SOURCE && guard > 0 {
                guard -= 1;
                let q = self.center(node as usize);
                out.push([q[0], y, q[1]]);
                node = self.parent[node as usize];
            }
            if node != SOURCE {
                return Vec::new();
            }
        }
        out.push(goal_pt);
        if self.base > 0.0 {
            out.push(self.goal);
        }
        out
    }
}

/// Length of a polyline on the floor plane, metres.
pub fn path_length(path: &[[f64; 3]]) -> f64 {
    path.windows(2)
        .map(|w| dist2([w[0][0], w[0][2]], [w[1][0], w[1][2]]))
        .sum()
}

type Key = (String, [u64; 3], u64);

/// Thread-safe cache of geodesic fields, one per (scene id, goal, agent radius).
///
/// A field of a 15 m x 12 m house takes about 0.4 MB; when more than `max_entries` fields
/// are cached the cache is emptied (fields are pure functions of their key, so results do
/// not change, only the build cost).
#[derive(Debug)]
pub struct GeodesicCache {
    map: Mutex<HashMap<Key, Arc<GeodesicField>>>,
    max_entries: usize,
}

impl Default for GeodesicCache {
    fn default() -> Self {
        GeodesicCache::new(4096)
    }
}

impl GeodesicCache {
    /// An empty cache holding at most `max_entries` fields.
    pub fn new(max_entries: usize) -> GeodesicCache {
        GeodesicCache {
            map: Mutex::new(HashMap::new()),
            max_entries: max_entries.max(1),
        }
    }

    /// The field of `goal` in `house`, built on first use.
    pub fn get(&self, house: &House, goal: [f64; 3], agent_radius: f64) -> Arc<GeodesicField> {
        let key: Key = (
            house.scene_id(),
            [goal[0].to_bits(), goal[1].to_bits(), goal[2].to_bits()],
            agent_radius.to_bits(),
        );
        if let Some(f) = self.lock().get(&key) {
            return f.clone();
        }
        // Build outside the lock so threads building different goals run in parallel.
        let field = Arc::new(GeodesicField::new(house, goal, agent_radius));
        let mut map = self.lock();
        if map.len() >= self.max_entries {
            map.clear();
        }
        map.entry(key).or_insert(field).clone()
    }

    /// Number of cached fields.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether the cache is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Key, Arc<GeodesicField>>> {
        // A panic while holding the lock cannot leave the map inconsistent (inserts are
        // single calls), so a poisoned lock is still usable.
        self.map.lock().unwrap_or_else(|e| e.into_inner())
    }
}
