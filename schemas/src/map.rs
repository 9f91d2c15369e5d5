//! A plane of values over a frame: what VisualBackProp makes of a policy's activations
//! (`qbc_train::attention`), what the report and the Rerun timelines draw over the frame, and
//! what a closed-loop trial records ([`crate::trial`]). Here, in the contract, because a
//! trial's frames carry it from `sim` to `viz`, and neither of those may depend on the other.

/// A plane of values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `height × width` values.
    pub values: Vec<f32>,
}

impl Map {
    /// Row and column of the largest value (the first of equal ones); `None` when empty.
    pub fn peak(&self) -> Option<(usize, usize)> {
        self.values
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .map(|(i, _)| (i / self.width.max(1), i % self.width.max(1)))
    }

    /// The map as a coloured overlay, RGBA per pixel: black-red-yellow-white with the value
    /// as opacity, so that the frame shows through where the policy does not look.
    pub fn heat_rgba(&self) -> Vec<u8> {
        let byte = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
        self.values
            .iter()
            .flat_map(|&v| {
                [
                    byte(3.0 * v),
                    byte(3.0 * v - 1.0),
                    byte(3.0 * v - 2.0),
                    byte(v.sqrt()),
                ]
            })
            .collect()
    }

    /// [`Map::heat_rgba`] composited over an RGB frame of the map's size (interleaved RGB, as
    /// a decoded PNG is): the picture a viewer shows with the overlay on. `None` when the
    /// frame has another size.
    pub fn over(&self, rgb: &[u8]) -> Option<Vec<u8>> {
        if rgb.len() != 3 * self.values.len() {
            return None;
        }
        let heat = self.heat_rgba();
        Some(
            rgb.chunks_exact(3)
                .zip(heat.chunks_exact(4))
                .flat_map(|(px, h)| {
                    let a = f32::from(h[3]) / 255.0;
                    let mix = |c: usize| {
                        (f32::from(h[c]) * a + f32::from(px[c]) * (1.0 - a)).round() as u8
                    };
                    [mix(0), mix(1), mix(2)]
                })
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlay_is_transparent_at_zero_and_white_at_one() {
        let m = Map {
            height: 1,
            width: 2,
            values: vec![0.0, 1.0],
        };
        assert_eq!(m.heat_rgba(), vec![0, 0, 0, 0, 255, 255, 255, 255]);
        assert_eq!(
            m.over(&[10, 20, 30, 10, 20, 30]),
            Some(vec![10, 20, 30, 255, 255, 255])
        );
        assert_eq!(m.over(&[1, 2, 3]), None);
    }

    #[test]
    fn peak_is_the_first_largest_value() {
        let m = Map {
            height: 2,
            width: 3,
            values: vec![0.0, 2.0, 1.0, 2.0, 0.0, 0.0],
        };
        assert_eq!(m.peak(), Some((0, 1)));
    }
}
