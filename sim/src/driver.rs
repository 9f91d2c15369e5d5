//! A human-like driver (DESIGN §10): pure pursuit along the route's centre line, seen with a
//! reaction delay, with correlated (Ornstein-Uhlenbeck) noise on the stick, a gentle start from
//! rest, slowing to stop on the line and holding still for 3 s. The two wrong operations of the
//! paper are injected on top of the same driver, so a bad drive differs from a clean one only
//! where its fault lies:
//! - **zigzag**: a steering oscillation over the middle of the route, at the clean speed;
//! - **no-stop**: no braking for the line; the driver drives on at the clean speed, past the
//!   line round the corner, and stops only `overshoot` metres later (a driver who missed the
//!   sign and stops once the corner is behind them).
//!
//! Every command comes with the clean driver's command at the same perceived state
//! ([`Command::clean`]): the ground truth of where a recorded action departs. The clean driver
//! has a hand of its own (its own rate-limited stick), so a no-stop drive departs from where
//! the clean driver starts braking, not only where it would already stand still; and once the
//! chair is past the clean stop, the clean driver's route goes on from the stick in hand (as it
//! does for the drives that pass that corridor on their way), so driving on departs nowhere,
//! and stopping there departs throughout.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use qbc_schemas::truth::DriveKind;

use crate::chair::{Pose, RATE_HZ};
use crate::course::Route;

/// How the driver drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Forward deflection on straight corridor.
    pub cruise: f64,
    /// Pure-pursuit look-ahead (m).
    pub lookahead: f64,
    /// Comfortable deceleration towards the line (m/s² at 1 m/s per unit of forward).
    pub decel: f64,
    /// Largest change of the forward deflection per second (a gentle hand).
    pub forward_rate: f64,
    /// Reaction delay (s): the driver acts on what was seen this long ago.
    pub delay: f64,
    /// Standard deviation of the stick noise (forward, turn).
    pub noise: [f64; 2],
    /// Correlation time of the noise (s).
    pub noise_tau: f64,
    /// Seconds at rest before setting off.
    pub rest: f64,
    /// Seconds held still on the line.
    pub hold: f64,
}

impl Default for Style {
    /// Cruise at 0.6 of full forward, 1 m look-ahead, braking at 0.3 m/s², 0.8 of full
    /// forward per second at most, 0.25 s reaction delay, noise σ 0.02 / 0.05 correlated over
    /// 0.8 s, 1 s at rest before setting off, 3 s held on the line.
    fn default() -> Self {
        Style {
            cruise: 0.6,
            lookahead: 1.0,
            decel: 0.3,
            forward_rate: 0.8,
            delay: 0.25,
            noise: [0.02, 0.05],
            noise_tau: 0.8,
            rest: 1.0,
            hold: 3.0,
        }
    }
}

/// How far before or past the line (m) a clean driver may aim to stop.
const STOP_SPREAD: f64 = 0.15;
/// Amplitude of the zigzag's turn oscillation.
const ZIGZAG_AMPLITUDE: f64 = 0.45;
/// Period of the zigzag (s).
const ZIGZAG_PERIOD: f64 = 2.4;
/// A chair this far past its clean stop (m) has missed it: the clean driver drives on.
const PAST_STOP: f64 = 0.3;

/// What the driver does at one control tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The stick, `[forward, turn]`: what the log records.
    pub action: [f64; 2],
    /// What the clean driver would have done at the same moment.
    pub clean: [f64; 2],
    /// The drive is over (held on its stop, or run out of route).
    pub done: bool,
}

/// Where in its drive the driver is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Rest,
    Driving,
    Holding { since: f64 },
}

/// One driver on one route.
#[derive(Debug, Clone)]
pub struct Driver {
    style: Style,
    kind: DriveKind,
    route: Route,
    /// The chair's top speed: how far the driver expects to roll during the reaction delay.
    v_max: f64,
    /// Where this driver, driving cleanly, stops: near the line.
    clean_stop_s: f64,
    /// Where this driver stops: the clean stop, or well past the line for a no-stop
    /// drive.
    stop_s: f64,
    /// The zigzag's stretch of route.
    zigzag: [f64; 2],
    /// When the zigzag began (s): its oscillation starts from zero there.
    zigzag_since: Option<f64>,
    rng: StdRng,
    noise: [f64; 2],
    seen: std::collections::VecDeque<Pose>,
    /// The stick the driver meant at the last tick, before the hand's noise: the rate limit
    /// acts on it. (Fed the noisy stick, the limit let the noise compound tick after tick:
    /// the forward wandered between 0.25 and 1.0 on straight corridor.)
    last: [f64; 2],
    /// The stick the clean driver meant at the last tick, in the same states.
    clean_last: [f64; 2],
    /// The chair has passed the clean stop: the clean driver's route goes on from there.
    clean_past_stop: bool,
    phase: Phase,
    t: f64,
}

impl Driver {
    /// A driver of `kind` on `route` of a chair with top speed `v_max` (m/s), its noise and its
    /// fault's details drawn from `seed`.
    pub fn new(route: Route, kind: DriveKind, style: Style, v_max: f64, seed: u64) -> Driver {
        let mut rng = StdRng::seed_from_u64(seed);
        let overshoot = rng.random_range(2.0..4.0);
        // Nobody stops on the very centimetre: each drive aims a little before or past the
        // line, so the clean drives show stopping over a band of views, not at one.
        let clean_stop_s = route.line_s + rng.random_range(-STOP_SPREAD..STOP_SPREAD);
        let stop_s = match kind {
            DriveKind::NoStop => route.line_s + overshoot,
            _ => clean_stop_s,
        };
        let zigzag = [2.0, route.line_s - 3.0];
        Driver {
            style,
            kind,
            route,
            v_max,
            clean_stop_s,
            stop_s,
            zigzag,
            zigzag_since: None,
            rng,
            noise: [0.0; 2],
            seen: std::collections::VecDeque::new(),
            last: [0.0; 2],
            clean_last: [0.0; 2],
            clean_past_stop: false,
            phase: Phase::Rest,
            t: 0.0,
        }
    }

    /// The next command, given the chair's true pose now.
    pub fn command(&mut self, pose: Pose) -> Command {
        let dt = 1.0 / f64::from(RATE_HZ);
        let st = self.style;
        self.seen.push_back(pose);
        let delay_ticks = (st.delay * f64::from(RATE_HZ)).round() as usize;
        while self.seen.len() > delay_ticks + 1 {
            self.seen.pop_front();
        }
        let seen = self.seen[0];
        // Ornstein-Uhlenbeck noise: correlated over `noise_tau`.
        let decay = (-dt / st.noise_tau).exp();
        for (k, n) in self.noise.iter_mut().enumerate() {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            *n = decay * *n + st.noise[k] * (1.0 - decay * decay).sqrt() * z;
        }
        let (s, _) = self.route.project(seen.position);
        // The clean driver has the same hand: the same noise on the same stick.
        let noisy = |a: [f64; 2]| match a[0] > 0.0 {
            // Forward noise in proportion to the deflection: it never reverses.
            true => [
                a[0] * (1.0 + self.noise[0] / st.cruise),
                a[1] + self.noise[1],
            ],
            false => [0.0, 0.0],
        };
        // Only a drive that means to stop elsewhere gets past its clean stop: a clean drive that
        // rolls a little too far is still holding on its own stop.
        let past_stop =
            self.stop_s > self.clean_stop_s + PAST_STOP && s > self.clean_stop_s + PAST_STOP;
        let clean_stop = if past_stop {
            // The clean driver placed here drives on from the stick in hand, as a drive
            // passing this corridor does.
            if !self.clean_past_stop {
                self.clean_past_stop = true;
                self.clean_last = self.last;
            }
            f64::INFINITY
        } else {
            self.clean_stop_s
        };
        let clean_meant = self.steer(seen, s, clean_stop, None, self.clean_last);
        let clean = noisy(clean_meant);
        let phase = self.phase;
        let meant = match self.phase {
            Phase::Rest => {
                if self.t >= st.rest {
                    self.phase = Phase::Driving;
                }
                [0.0, 0.0]
            }
            Phase::Holding { .. } => [0.0, 0.0],
            Phase::Driving => {
                let zigzag = (self.kind == DriveKind::Zigzag
                    && (self.zigzag[0]..self.zigzag[1]).contains(&s))
                .then(|| self.t - *self.zigzag_since.get_or_insert(self.t));
                let a = self.steer(seen, s, self.stop_s, zigzag, self.last);
                if a[0] <= 0.0 {
                    self.phase = Phase::Holding { since: self.t };
                }
                a
            }
        };
        let action = noisy(meant);
        // While resting, or holding on its own stop, the clean driver rests or holds too.
        let (clean, clean_meant) = match phase {
            Phase::Rest => (action, meant),
            Phase::Holding { .. } if !past_stop => (action, meant),
            _ => (clean, clean_meant),
        };
        let action = action.map(|x| x.clamp(-1.0, 1.0));
        self.last = meant.map(|x| x.clamp(-1.0, 1.0));
        self.clean_last = clean_meant.map(|x| x.clamp(-1.0, 1.0));
        self.t += dt;
        let done = match self.phase {
            Phase::Holding { since } => self.t - since >= st.hold + 0.5,
            _ => s >= self.route.length() - 0.5,
        };
        Command {
            action,
            clean: clean.map(|x| x.clamp(-1.0, 1.0)),
            done,
        }
    }

    /// Pure pursuit towards the look-ahead point and a speed that stops at `stop_s`, from the
    /// stick `last` meant at the last tick (rate-limited), with the zigzag's oscillation
    /// `zigzag` seconds into it.
    fn steer(
        &self,
        seen: Pose,
        s: f64,
        stop_s: f64,
        zigzag: Option<f64>,
        last: [f64; 2],
    ) -> [f64; 2] {
        let st = self.style;
        let dt = 1.0 / f64::from(RATE_HZ);
        let target = self.route.at(s + st.lookahead);
        let alpha =
            (target[1] - seen.position[1]).atan2(target[0] - seen.position[0]) - seen.heading;
        let alpha = alpha.sin().atan2(alpha.cos());
        let curvature = 2.0 * alpha.sin() / st.lookahead;
        // The meant forward never exceeds the cruise: the turn is planned at cruising speed.
        let mut turn = (st.cruise * curvature).clamp(-1.0, 1.0);
        // Braking anticipates where the chair is by now, as a driver who knows the delay does.
        let to_stop = (stop_s - s - last[0] * self.v_max * st.delay).max(0.0);
        let braking = (2.0 * st.decel * to_stop).sqrt();
        let wanted = (st.cruise - 0.25 * turn.abs()).min(braking);
        let step = st.forward_rate * dt;
        let forward = wanted.clamp(last[0] - step, last[0] + step).max(0.0);
        let forward = if to_stop < 0.03 { 0.0 } else { forward };
        if let Some(t) = zigzag {
            turn += ZIGZAG_AMPLITUDE * (2.0 * std::f64::consts::PI * t / ZIGZAG_PERIOD).sin();
        }
        [forward, turn]
    }
}
