//! The chair's forward camera, rendered first-person by ray casting (one ray per image column,
//! the floor and ceiling cast per pixel): walls with their shelves and objects, the floor with
//! the stop lines, a ceiling with lights, and the stop sign standing in perspective, depth
//! tested against the walls. A small hand-written renderer: no crate renders a 2.5-D corridor
//! to pixels without a GPU, and this one is deterministic to the bit for a given pose.

use crate::course::{BOARDS, Course, Item, P2, SHELF_TOP, WALL_HEIGHT, Wall};

/// The camera on the chair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Horizontal field of view (rad); pixels are square.
    pub hfov: f64,
    /// Height of the lens above the floor (m).
    pub mount_height: f64,
}

impl Default for Camera {
    /// 320×240 with a RealSense D435's 69° horizontal field of view, 1.1 m up (a seated
    /// driver's eye level on a WHILL).
    fn default() -> Self {
        Camera {
            width: 320,
            height: 240,
            hfov: 69f64.to_radians(),
            mount_height: 1.1,
        }
    }
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Interleaved RGB, `width × height × 3`.
    pub rgb: Vec<u8>,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The stop sign's face as a box `[x0, y0, x1, y1]` (end exclusive), when any is in view.
    pub sign_box: Option<[u32; 4]>,
    /// Pixels of the sign's face in view.
    pub sign_pixels: u32,
}

/// The stop sign: an octagon on a pole.
mod sign {
    /// Height of the face's centre (m).
    pub const CENTRE: f64 = 1.35;
    /// Apothem of the octagonal face (m).
    pub const APOTHEM: f64 = 0.3;
    /// Half the pole's width (m).
    pub const POLE: f64 = 0.025;

    /// "STOP" in a 3×5 block font, rows top first.
    const LETTERS: [[&str; 5]; 4] = [
        ["###", "#..", "###", "..#", "###"],
        ["###", ".#.", ".#.", ".#.", ".#."],
        ["###", "#.#", "#.#", "#.#", "###"],
        ["###", "#.#", "###", "#..", "#.."],
    ];

    /// Whether the face's point `(x, y)` (in apothems from the centre, y up) is lettering:
    /// four letters of 3 cells and gaps of 1 across 1.3 apothems, 5 cells high.
    pub fn lettering(x: f64, y: f64) -> bool {
        let (width, height) = (1.3, 0.45);
        let (cx, cy) = (
            (x + width / 2.0) / width * 15.0,
            (height / 2.0 - y) / height * 5.0,
        );
        if !(0.0..15.0).contains(&cx) || !(0.0..5.0).contains(&cy) {
            return false;
        }
        let (letter, column) = ((cx as usize) / 4, (cx as usize) % 4);
        column < 3 && LETTERS[letter][cy as usize].as_bytes()[column] == b'#'
    }
}

/// Renders what `camera` sees from `position` with `heading` on `course`, under a light of
/// `light` (1 = nominal).
pub fn render(course: &Course, camera: &Camera, position: P2, heading: f64, light: f64) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let f = (w as f64 / 2.0) / (camera.hfov / 2.0).tan();
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let hc = camera.mount_height;
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![f64::INFINITY; w];
    for u in 0..w {
        let offset = ((cx - (u as f64 + 0.5)) / f).atan();
        let dir = [(heading + offset).cos(), (heading + offset).sin()];
        let hit = nearest_wall(course, position, dir);
        let z = hit.map_or(f64::INFINITY, |(t, _, _)| t * offset.cos());
        depth[u] = z;
        let (top, bottom) = (cy - f * (WALL_HEIGHT - hc) / z, cy + f * hc / z);
        let items: Vec<&Item> = match hit {
            Some((_, wall, s)) => wall
                .items
                .iter()
                .filter(|i| i.s[0] <= s && s < i.s[1])
                .collect(),
            None => Vec::new(),
        };
        for v in 0..h {
            let row = v as f64 + 0.5;
            let c = if row < top {
                let zc = (WALL_HEIGHT - hc) * f / (cy - row);
                let p = along(position, dir, zc / offset.cos());
                shade(ceiling(p), light / (1.0 + 0.03 * zc))
            } else if row > bottom {
                let zf = hc * f / (row - cy);
                let p = along(position, dir, zf / offset.cos());
                shade(floor(course, p), light / (1.0 + 0.05 * zf))
            } else if let Some((_, wall, s)) = hit {
                let height = hc + (cy - row) * z / f;
                // Faces along y a little darker than faces along x: the corners read as corners.
                let facing = if (wall.a[0] - wall.b[0]).abs() < 1e-9 {
                    0.9
                } else {
                    1.0
                };
                shade(
                    wall_colour(wall, &items, s, height),
                    light * facing / (1.0 + 0.06 * z),
                )
            } else {
                [0, 0, 0]
            };
            rgb[(v * w + u) * 3..(v * w + u) * 3 + 3].copy_from_slice(&c);
        }
    }
    let (sign_box, sign_pixels) = draw_sign(
        course.sign,
        camera,
        position,
        heading,
        light,
        &depth,
        &mut rgb,
    );
    Frame {
        rgb,
        width: camera.width,
        height: camera.height,
        sign_box,
        sign_pixels,
    }
}

/// The nearest wall face a ray from `p` along the unit vector `d` hits: distance along the
/// ray, the wall, and the position along the wall.
fn nearest_wall(course: &Course, p: P2, d: P2) -> Option<(f64, &Wall, f64)> {
    let mut best: Option<(f64, &Wall, f64)> = None;
    for wall in &course.walls {
        let e = [wall.b[0] - wall.a[0], wall.b[1] - wall.a[1]];
        let denom = d[0] * e[1] - d[1] * e[0];
        if denom.abs() < 1e-12 {
            continue;
        }
        let q = [wall.a[0] - p[0], wall.a[1] - p[1]];
        let t = (q[0] * e[1] - q[1] * e[0]) / denom;
        let s = (q[0] * d[1] - q[1] * d[0]) / denom;
        if t > 1e-6 && (0.0..=1.0).contains(&s) && best.is_none_or(|b| t < b.0) {
            best = Some((t, wall, s * wall.length()));
        }
    }
    best
}

fn along(p: P2, d: P2, t: f64) -> P2 {
    [p[0] + t * d[0], p[1] + t * d[1]]
}

fn shade(c: [u8; 3], k: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * k).round().clamp(0.0, 255.0) as u8)
}

/// A wall at `s` along it and `height` above the floor: shelf posts, boards, the objects on
/// them (`items`, those covering `s`), the shelves' backs, the plain wall and its skirting.
fn wall_colour(wall: &Wall, items: &[&Item], s: f64, height: f64) -> [u8; 3] {
    let Some(unit) = wall.shelves.iter().find(|u| u[0] <= s && s < u[1]) else {
        return if height < 0.1 { [95, 90, 85] } else { wall.rgb };
    };
    if height > SHELF_TOP {
        return wall.rgb;
    }
    if s - unit[0] < 0.04 || unit[1] - s < 0.04 {
        return [80, 80, 88];
    }
    if BOARDS.iter().any(|b| (height - b).abs() < 0.02) {
        return [140, 100, 62];
    }
    match items.iter().find(|i| i.h[0] <= height && height < i.h[1]) {
        Some(item) => item.rgb,
        None => [150, 142, 128],
    }
}

/// The floor at `p`: grey tiles of 0.6 m and the white stop lines.
fn floor(course: &Course, p: P2) -> [u8; 3] {
    if course
        .lines
        .iter()
        .any(|l| (l[0]..=l[2]).contains(&p[0]) && (l[1]..=l[3]).contains(&p[1]))
    {
        return [236, 236, 228];
    }
    let tile = ((p[0] / 0.6).floor() + (p[1] / 0.6).floor()) as i64;
    if tile.rem_euclid(2) == 0 {
        [122, 124, 118]
    } else {
        [112, 114, 110]
    }
}

/// The ceiling at `p`: light panels every 3 m.
fn ceiling(p: P2) -> [u8; 3] {
    if p[0].rem_euclid(3.0) < 0.6 && p[1].rem_euclid(3.0) < 0.6 {
        [250, 250, 240]
    } else {
        [212, 212, 206]
    }
}

/// Draws the stop sign standing at `foot` (its face always turned to the camera), behind
/// nothing nearer than `depth`; returns the face's box and pixel count.
fn draw_sign(
    foot: P2,
    camera: &Camera,
    position: P2,
    heading: f64,
    light: f64,
    depth: &[f64],
    rgb: &mut [u8],
) -> (Option<[u32; 4]>, u32) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let f = (w as f64 / 2.0) / (camera.hfov / 2.0).tan();
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let rel = [foot[0] - position[0], foot[1] - position[1]];
    let z = rel[0] * heading.cos() + rel[1] * heading.sin();
    let left = -rel[0] * heading.sin() + rel[1] * heading.cos();
    if z < 0.2 {
        return (None, 0);
    }
    let uc = cx - f * left / z;
    let half = f * sign::APOTHEM / z;
    let (u0, u1) = (
        (uc - half).floor().max(0.0) as usize,
        ((uc + half).ceil().max(0.0) as usize).min(w),
    );
    let (mut bbox, mut pixels) = ([u32::MAX, u32::MAX, 0, 0], 0u32);
    let k = light / (1.0 + 0.06 * z);
    for u in u0..u1 {
        if depth[u] <= z {
            continue;
        }
        let x = (u as f64 + 0.5 - uc) * z / f;
        for v in 0..h {
            let y = camera.mount_height + (cy - (v as f64 + 0.5)) * z / f - sign::CENTRE;
            let a = sign::APOTHEM;
            let inside = |a: f64| x.abs().max(y.abs()) <= a && x.abs() + y.abs() <= a * 2f64.sqrt();
            let c = if inside(a) {
                pixels += 1;
                let (u, v) = (u as u32, v as u32);
                bbox = [
                    bbox[0].min(u),
                    bbox[1].min(v),
                    bbox[2].max(u + 1),
                    bbox[3].max(v + 1),
                ];
                // A white rim and the white lettering.
                if !inside(0.88 * a) || sign::lettering(x / a, y / a) {
                    [240, 240, 240]
                } else {
                    [200, 22, 28]
                }
            } else if x.abs() < sign::POLE && y < -a && y > -sign::CENTRE - camera.mount_height {
                [105, 105, 112]
            } else {
                continue;
            };
            rgb[(v * w + u) * 3..(v * w + u) * 3 + 3].copy_from_slice(&shade(c, k));
        }
    }
    ((pixels > 0).then_some(bbox), pixels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::course::{Direction, Pattern};

    fn pose_before_line(course: &Course, metres: f64) -> (P2, f64) {
        let route = course.route(Pattern {
            direction: Direction::Ccw,
            start: 0,
        });
        let p = route.at(route.line_s - metres);
        (p, std::f64::consts::FRAC_PI_2)
    }

    #[test]
    fn the_sign_grows_as_the_chair_approaches_and_its_box_covers_its_pixels() {
        let course = Course::new(0);
        let cam = Camera::default();
        let mut last = 0;
        for metres in [6.0, 4.0, 2.0, 0.0] {
            let (p, heading) = pose_before_line(&course, metres);
            let frame = render(&course, &cam, p, heading, 1.0);
            let b = frame.sign_box.expect("the sign is in view");
            assert!(
                frame.sign_pixels > last,
                "{metres} m: {} px",
                frame.sign_pixels
            );
            last = frame.sign_pixels;
            // Every pixel of the sign's red, whatever its shading, lies in the box (the red
            // objects on the shelves are less saturated), and the box is mostly face.
            let area = (b[2] - b[0]) * (b[3] - b[1]);
            assert!(frame.sign_pixels * 10 >= area * 6, "{metres} m: {b:?}");
            for (i, px) in frame.rgb.chunks_exact(3).enumerate() {
                let (x, y) = ((i % 320) as u32, (i / 320) as u32);
                let [red, green, blue] = [px[0], px[1], px[2]].map(u32::from);
                if red > 60 && red > 4 * green && red > 4 * blue {
                    assert!(
                        x >= b[0] && x < b[2] && y >= b[1] && y < b[3],
                        "red at {x},{y}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_sign_is_absent_out_of_view_and_behind_walls() {
        let course = Course::new(0);
        let cam = Camera::default();
        // On the bottom leg, looking straight at the sign: the inner block hides it.
        let (p, sign) = ([8.0, 1.0], course.sign);
        let towards = (sign[1] - p[1]).atan2(sign[0] - p[0]);
        let behind_walls = render(&course, &cam, p, towards, 1.0);
        assert_eq!(behind_walls.sign_box, None);
        // Before the line, looking back down the corridor.
        let (p, _) = pose_before_line(&course, 3.0);
        let facing_away = render(&course, &cam, p, -std::f64::consts::FRAC_PI_2, 1.0);
        assert_eq!(facing_away.sign_box, None);
    }

    #[test]
    fn the_image_changes_with_heading_and_offset_and_is_deterministic() {
        let course = Course::new(0);
        let cam = Camera::default();
        let base = render(&course, &cam, [5.0, 1.0], 0.0, 1.0);
        assert_eq!(base, render(&course, &cam, [5.0, 1.0], 0.0, 1.0));
        let differ = |a: &Frame, b: &Frame| {
            a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count() as f64 / a.rgb.len() as f64
        };
        assert!(differ(&base, &render(&course, &cam, [5.0, 1.0], 0.1, 1.0)) > 0.2);
        assert!(differ(&base, &render(&course, &cam, [5.0, 1.3], 0.0, 1.0)) > 0.2);
        assert!(differ(&base, &render(&course, &cam, [5.0, 1.0], 0.0, 1.1)) > 0.5);
    }
}
