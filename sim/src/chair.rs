//! The chair: unicycle kinematics from the joystick (DESIGN §10: `v = v_max·forward`,
//! `ω = ω_max·turn`) at 50 Hz, the dead zone a real chair has around the stick's centre, and
//! contact with the walls.

use crate::course::{Course, P2, dist};

/// Control rate (Hz): the joystick's and the kinematics'.
pub const RATE_HZ: u32 = 50;

/// Where the chair is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (m).
    pub position: P2,
    /// Heading (rad, counter-clockwise from +x).
    pub heading: f64,
}

/// The chair's response to the joystick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chair {
    /// Speed at full forward deflection (m/s).
    pub v_max: f64,
    /// Turn rate at full turn deflection (rad/s, positive to the left).
    pub w_max: f64,
    /// Deflections below these (forward, turn) are ignored, as a real chair ignores a stick
    /// that is not quite centred.
    pub dead_zone: [f64; 2],
    /// Radius of the chair's footprint (m): closer to a wall is a contact.
    pub radius: f64,
}

impl Default for Chair {
    /// A WHILL Model CR in its indoor setting: 1 m/s, 1 rad/s, dead zone 0.02 on both axes,
    /// 0.35 m footprint radius.
    fn default() -> Self {
        Chair {
            v_max: 1.0,
            w_max: 1.0,
            dead_zone: [0.02, 0.02],
            radius: 0.35,
        }
    }
}

/// What one control step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The new pose.
    pub pose: Pose,
    /// Speed actually driven (m/s).
    pub speed: f64,
    /// The chair touched a wall (it slides along it, or stays where it was).
    pub contact: bool,
}

impl Chair {
    /// One control period (1 / [`RATE_HZ`]) under the joystick `action = [forward, turn]`.
    pub fn step(&self, course: &Course, pose: Pose, action: [f64; 2]) -> Step {
        let dt = 1.0 / f64::from(RATE_HZ);
        let live = |x: f64, dz: f64| {
            if x.abs() < dz {
                0.0
            } else {
                x.clamp(-1.0, 1.0)
            }
        };
        let v = self.v_max * live(action[0], self.dead_zone[0]);
        let w = self.w_max * live(action[1], self.dead_zone[1]);
        let heading = pose.heading + w * dt;
        let mid = pose.heading + 0.5 * w * dt;
        let position = [
            pose.position[0] + v * mid.cos() * dt,
            pose.position[1] + v * mid.sin() * dt,
        ];
        let clear = |p: P2| course.wall_distance(p) >= self.radius;
        if v == 0.0 || clear(position) {
            return Step {
                pose: Pose { position, heading },
                speed: v,
                contact: false,
            };
        }
        // A contact: the chair slides along the wall (the walls are axis-aligned) with what
        // is left of its motion, or stays where it was.
        let (dx, dy) = (
            position[0] - pose.position[0],
            position[1] - pose.position[1],
        );
        let slides = [
            [pose.position[0] + dx, pose.position[1]],
            [pose.position[0], pose.position[1] + dy],
        ];
        let (position, moved) = slides
            .into_iter()
            .map(|p| (p, dist(p, pose.position)))
            .filter(|(p, d)| *d > 0.0 && clear(*p))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((pose.position, 0.0));
        Step {
            pose: Pose { position, heading },
            speed: moved / dt * v.signum(),
            contact: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unicycle_dead_zone_and_walls() {
        let course = Course::new(0);
        let chair = Chair::default();
        let start = Pose {
            position: [5.0, 1.0],
            heading: 0.0,
        };
        let s = chair.step(&course, start, [0.5, 0.0]);
        assert!((s.pose.position[0] - 5.01).abs() < 1e-12 && !s.contact);
        let still = chair.step(&course, start, [0.015, 0.015]);
        assert_eq!((still.pose, still.speed), (start, 0.0));
        let turned = chair.step(&course, start, [0.0, 1.0]);
        assert!((turned.pose.heading - 0.02).abs() < 1e-12);
        let at_wall = Pose {
            position: [5.0, 0.36],
            heading: -std::f64::consts::FRAC_PI_2,
        };
        let hit = chair.step(&course, at_wall, [1.0, 0.0]);
        assert!(hit.contact && hit.pose.position == at_wall.position);
        // At an angle to the wall it slides along it.
        let slanted = Pose {
            heading: -std::f64::consts::FRAC_PI_4,
            ..at_wall
        };
        let slid = chair.step(&course, slanted, [1.0, 0.0]);
        assert!(slid.contact && slid.speed > 0.0 && slid.pose.position[1] == at_wall.position[1]);
    }
}
