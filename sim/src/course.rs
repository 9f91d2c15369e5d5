//! The paper's course (DESIGN §10): a rectangular indoor loop corridor lined with shelves of
//! coloured everyday objects, a stop sign in the outer corner of the second corner from the
//! starts, and a stop line across the corridor on each approach to it.
//!
//! World frame: x to the right, y up, metres; headings counter-clockwise from +x. The outer
//! walls are the rectangle `[0, LENGTH] × [0, WIDTH]`, the inner block is that rectangle shrunk
//! by the corridor's width, and the centre line runs half a corridor from each wall.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Outer length of the loop along x (m).
pub const LENGTH: f64 = 16.0;
/// Outer width of the loop along y (m).
pub const WIDTH: f64 = 10.0;
/// Width of the corridor (m).
pub const CORRIDOR: f64 = 2.0;
/// Height of the walls (m).
pub const WALL_HEIGHT: f64 = 2.4;
/// How far before the corner's centre point the stop line lies, along the approach (m).
pub const LINE_BEFORE_CORNER: f64 = 1.5;
/// Half the stop line's width along the direction of travel (m).
pub const LINE_HALF_WIDTH: f64 = 0.08;

/// A point or vector in the plane.
pub type P2 = [f64; 2];

/// A coloured box standing on a shelf board, on a wall: `s` along the wall from its start,
/// `h` above the floor (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Item {
    /// Along the wall: from, to.
    pub s: [f64; 2],
    /// Height above the floor: from, to.
    pub h: [f64; 2],
    /// Colour.
    pub rgb: [u8; 3],
}

/// One wall face, from `a` to `b`, seen from the corridor.
#[derive(Debug, Clone, PartialEq)]
pub struct Wall {
    /// Start.
    pub a: P2,
    /// End.
    pub b: P2,
    /// The plain wall's colour.
    pub rgb: [u8; 3],
    /// Shelf units as `[from, to]` along the wall.
    pub shelves: Vec<[f64; 2]>,
    /// What stands on the shelves.
    pub items: Vec<Item>,
}

impl Wall {
    /// Length (m).
    pub fn length(&self) -> f64 {
        dist(self.a, self.b)
    }
}

/// Direction of travel around the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Counter-clockwise: along the bottom, then up the right side to the sign.
    Ccw,
    /// Clockwise: up the left side, then along the top to the sign.
    Cw,
}

/// Where a drive starts: a direction and one of its four start points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Pattern {
    /// Direction of travel.
    pub direction: Direction,
    /// Start point 0-3, the farthest from the sign first.
    pub start: usize,
}

impl Pattern {
    /// The paper's 8 patterns: both directions × four start points.
    pub fn all() -> Vec<Pattern> {
        [Direction::Ccw, Direction::Cw]
            .into_iter()
            .flat_map(|direction| (0..4).map(move |start| Pattern { direction, start }))
            .collect()
    }

    /// `ccw-0` … `cw-3`.
    pub fn name(&self) -> String {
        let d = match self.direction {
            Direction::Ccw => "ccw",
            Direction::Cw => "cw",
        };
        format!("{d}-{}", self.start)
    }

    /// Parses [`Pattern::name`].
    pub fn parse(s: &str) -> Option<Pattern> {
        Pattern::all().into_iter().find(|p| p.name() == s)
    }
}

/// The route of one pattern along the centre line: from its start, round the first corner, to
/// the stop line and on past it (where a no-stop drive goes).
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// The pattern.
    pub pattern: Pattern,
    /// Polyline vertices; the first is the start.
    pub points: Vec<P2>,
    /// Arc length at each vertex.
    pub lengths: Vec<f64>,
    /// Arc length of the stop line.
    pub line_s: f64,
}

impl Route {
    /// Total arc length.
    pub fn length(&self) -> f64 {
        self.lengths.last().copied().unwrap_or(0.0)
    }

    /// Start pose: position and heading along the first segment.
    pub fn start(&self) -> (P2, f64) {
        let (a, b) = (self.points[0], self.points[1]);
        (a, (b[1] - a[1]).atan2(b[0] - a[0]))
    }

    /// The point at arc length `s` (clamped to the route).
    pub fn at(&self, s: f64) -> P2 {
        let s = s.clamp(0.0, self.length());
        let i = self
            .lengths
            .partition_point(|&l| l <= s)
            .clamp(1, self.points.len() - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        let t = (s - self.lengths[i - 1]) / (self.lengths[i] - self.lengths[i - 1]).max(1e-9);
        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
    }

    /// Arc length of the route's point nearest to `p`, and the signed lateral offset (left of
    /// the direction of travel positive).
    pub fn project(&self, p: P2) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for i in 1..self.points.len() {
            let (a, b) = (self.points[i - 1], self.points[i]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len = dist(a, b).max(1e-9);
            let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / (len * len)).clamp(0.0, 1.0);
            let q = [a[0] + t * d[0], a[1] + t * d[1]];
            let e = dist(p, q);
            if e < best.0 {
                let side = d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0]);
                best = (e, self.lengths[i - 1] + t * len, e * side.signum());
            }
        }
        (best.1, best.2)
    }
}

/// The whole course: walls with their shelves, the stop sign and the stop lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Course {
    /// Every wall face.
    pub walls: Vec<Wall>,
    /// The stop sign's foot.
    pub sign: P2,
    /// The stop lines as floor rectangles `[x0, y0, x1, y1]`.
    pub lines: Vec<[f64; 4]>,
}

/// Distance between two points.
pub fn dist(a: P2, b: P2) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Colours of everyday objects on the shelves.
const PALETTE: [[u8; 3]; 10] = [
    [200, 60, 50],
    [60, 110, 190],
    [230, 190, 60],
    [70, 150, 80],
    [150, 90, 160],
    [230, 130, 50],
    [240, 240, 235],
    [90, 70, 50],
    [60, 170, 170],
    [180, 180, 190],
];

/// Half a corridor: where the centre line runs.
const HALF: f64 = CORRIDOR / 2.0;

impl Course {
    /// The course with its shelves and objects placed from `seed` (irregular, repeatable).
    pub fn new(seed: u64) -> Course {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_c0de);
        let (l, w, c) = (LENGTH, WIDTH, CORRIDOR);
        // Faces run so that the corridor is on their left.
        let outer = [
            ([0.0, 0.0], [l, 0.0]),
            ([l, 0.0], [l, w]),
            ([l, w], [0.0, w]),
            ([0.0, w], [0.0, 0.0]),
        ];
        let inner = [
            ([l - c, c], [c, c]),
            ([l - c, w - c], [l - c, c]),
            ([c, w - c], [l - c, w - c]),
            ([c, c], [c, w - c]),
        ];
        let mut walls = Vec::new();
        for (k, (a, b)) in outer.into_iter().chain(inner).enumerate() {
            let rgb = if k < 4 {
                [205, 200, 188]
            } else {
                [188, 194, 204]
            };
            walls.push(shelved_wall(a, b, rgb, &mut rng));
        }
        Course {
            walls,
            sign: [l - 0.3, w - 0.3],
            lines: vec![
                // Counter-clockwise approach: up the right side.
                [
                    l - c,
                    w - HALF - LINE_BEFORE_CORNER - LINE_HALF_WIDTH,
                    l,
                    w - HALF - LINE_BEFORE_CORNER + LINE_HALF_WIDTH,
                ],
                // Clockwise approach: along the top to the right.
                [
                    l - HALF - LINE_BEFORE_CORNER - LINE_HALF_WIDTH,
                    w - c,
                    l - HALF - LINE_BEFORE_CORNER + LINE_HALF_WIDTH,
                    w,
                ],
            ],
        }
    }

    /// The route of `pattern`: its start on the leg before the first corner, then the centre
    /// line round the first corner and the sign's corner, 6 m past it.
    pub fn route(&self, pattern: Pattern) -> Route {
        let (l, w) = (LENGTH, WIDTH);
        let (c0, c1, c2, c3) = (
            [HALF, HALF],
            [l - HALF, HALF],
            [l - HALF, w - HALF],
            [HALF, w - HALF],
        );
        // Start points spread over the leg before the first corner, farthest first.
        let frac = [0.1, 0.3, 0.5, 0.7][pattern.start.min(3)];
        let (start, corners, after) = match pattern.direction {
            Direction::Ccw => (
                [c0[0] + frac * (c1[0] - c0[0]), HALF],
                [c1, c2],
                [c2[0] - 6.0, c2[1]],
            ),
            Direction::Cw => (
                [HALF, c0[1] + frac * (c3[1] - c0[1])],
                [c3, c2],
                [c2[0], c2[1] - 6.0],
            ),
        };
        let points = vec![start, corners[0], corners[1], after];
        let mut lengths = vec![0.0];
        for i in 1..points.len() {
            lengths.push(lengths[i - 1] + dist(points[i - 1], points[i]));
        }
        let line_s = lengths[2] - LINE_BEFORE_CORNER;
        Route {
            pattern,
            points,
            lengths,
            line_s,
        }
    }

    /// Distance from `p` to the nearest wall face.
    pub fn wall_distance(&self, p: P2) -> f64 {
        self.walls
            .iter()
            .map(|wall| segment_distance(p, wall.a, wall.b))
            .fold(f64::INFINITY, f64::min)
    }
}

/// Distance from `p` to the segment `a`-`b`.
pub fn segment_distance(p: P2, a: P2, b: P2) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-12);
    let t = (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0);
    dist(p, [a[0] + t * d[0], a[1] + t * d[1]])
}

/// Shelf boards' heights (m): objects stand on them.
pub const BOARDS: [f64; 4] = [0.08, 0.55, 1.0, 1.45];
/// Top of a shelf unit (m).
pub const SHELF_TOP: f64 = 1.85;

/// A wall lined with shelf units (1-1.6 m wide, gaps between some) carrying boxes of random
/// colours, widths and heights at irregular spacing.
fn shelved_wall(a: P2, b: P2, rgb: [u8; 3], rng: &mut StdRng) -> Wall {
    let length = dist(a, b);
    let (mut shelves, mut items) = (Vec::new(), Vec::new());
    let mut s = rng.random_range(0.1..0.8);
    while s < length - 0.6 {
        let end = (s + rng.random_range(1.0..1.6)).min(length - 0.1);
        shelves.push([s, end]);
        for board in BOARDS {
            let mut x = s + rng.random_range(0.02..0.15);
            while x < end - 0.12 {
                let width = rng.random_range(0.08..0.32);
                let height = rng.random_range(0.1..0.38);
                if x + width > end - 0.02 {
                    break;
                }
                items.push(Item {
                    s: [x, x + width],
                    h: [board + 0.02, board + 0.02 + height],
                    rgb: PALETTE[rng.random_range(0..PALETTE.len())],
                });
                x += width + rng.random_range(0.01..0.25);
            }
        }
        s = end
            + if rng.random_bool(0.3) {
                rng.random_range(0.4..1.2)
            } else {
                0.05
            };
    }
    Wall {
        a,
        b,
        rgb,
        shelves,
        items,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_reach_the_sign_corner_second_and_the_line_lies_before_it() {
        let course = Course::new(0);
        for p in Pattern::all() {
            let r = course.route(p);
            assert_eq!(r.points[2], [LENGTH - HALF, WIDTH - HALF], "{}", p.name());
            let line = r.at(r.line_s);
            assert!(
                course
                    .lines
                    .iter()
                    .any(|l| (l[0]..=l[2]).contains(&line[0]) && (l[1]..=l[3]).contains(&line[1])),
                "{}: the route's line point {line:?} is on a stop line",
                p.name()
            );
            let (s, lateral) = r.project(r.at(r.line_s));
            assert!((s - r.line_s).abs() < 1e-9 && lateral.abs() < 1e-9);
            assert!(course.wall_distance(r.start().0) >= HALF - 1e-9);
        }
        assert_eq!(Pattern::all().len(), 8);
        assert_eq!(Pattern::parse("cw-2").map(|p| p.start), Some(2));
    }

    #[test]
    fn lateral_offset_is_positive_to_the_left() {
        let course = Course::new(0);
        let r = course.route(Pattern {
            direction: Direction::Ccw,
            start: 0,
        });
        // Along the bottom leg heading +x, left is +y.
        let (_, lateral) = r.project([5.0, HALF + 0.2]);
        assert!((lateral - 0.2).abs() < 1e-9, "{lateral}");
    }

    #[test]
    fn shelves_are_irregular_but_repeatable() {
        assert_eq!(Course::new(3), Course::new(3));
        assert_ne!(Course::new(3).walls[0].items, Course::new(4).walls[0].items);
        for wall in &Course::new(3).walls {
            assert!(!wall.items.is_empty());
            for item in &wall.items {
                assert!(item.s[0] >= 0.0 && item.s[1] <= wall.length());
            }
        }
    }
}
