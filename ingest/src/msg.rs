//! The ROS message types qbc reads, decoded from ROS 1 serialisation or ROS 2 CDR.
//!
//! Written by hand rather than through a serde CDR crate: one cursor serves both wire formats
//! (they differ only in alignment, the string terminator and the header's `seq`), image payloads
//! are borrowed instead of copied element by element, and every length is checked against the
//! bytes present before anything is allocated. `.db3` files carry no message definitions, so the
//! layouts of these seven types are built in.

use crate::error::MsgError;

/// The message types qbc understands, in their ROS 1 and ROS 2 spellings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum MsgKind {
    /// `sensor_msgs/Image`.
    Image,
    /// `sensor_msgs/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/Joy`.
    Joy,
    /// `geometry_msgs/Twist`.
    Twist,
    /// `geometry_msgs/TwistStamped`.
    TwistStamped,
}

impl MsgKind {
    /// Recognises `pkg/Name` and `pkg/msg/Name`.
    pub fn from_type(msg_type: &str) -> Option<MsgKind> {
        let normal = msg_type.replace("/msg/", "/");
        Some(match normal.as_str() {
            "sensor_msgs/Image" => MsgKind::Image,
            "sensor_msgs/CompressedImage" => MsgKind::CompressedImage,
            "sensor_msgs/Joy" => MsgKind::Joy,
            "geometry_msgs/Twist" => MsgKind::Twist,
            "geometry_msgs/TwistStamped" => MsgKind::TwistStamped,
            _ => return None,
        })
    }

    /// A camera message.
    pub fn is_image(self) -> bool {
        matches!(self, MsgKind::Image | MsgKind::CompressedImage)
    }

    /// A joystick or velocity command.
    pub fn is_action(self) -> bool {
        !self.is_image()
    }
}

/// The wire format of a log's messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// ROS 1: little-endian, packed, strings without terminator, `Header` has `seq`.
    Ros1,
    /// ROS 2 CDR with its 4-byte encapsulation header, aligned, strings NUL-terminated.
    Cdr,
}

/// `sensor_msgs/Image`, borrowing its pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMsg<'a> {
    /// Header stamp, ns.
    pub stamp_ns: i64,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `rgb8`, `bgr8`, …
    pub encoding: &'a str,
    /// Byte order of multi-byte pixels.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// Pixel bytes.
    pub data: &'a [u8],
}

/// `sensor_msgs/CompressedImage`, borrowing its bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImageMsg<'a> {
    /// Header stamp, ns.
    pub stamp_ns: i64,
    /// `jpeg`, `png`, or RealSense's `rgb8; jpeg compressed bgr8`.
    pub format: &'a str,
    /// The encoded image.
    pub data: &'a [u8],
}

/// An action message: Joy axes or Twist velocities.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionMsg {
    /// `sensor_msgs/Joy`.
    Joy {
        /// Header stamp, ns.
        stamp_ns: i64,
        /// The axes.
        axes: Vec<f32>,
    },
    /// `geometry_msgs/Twist` (no stamp) or `TwistStamped`.
    Twist {
        /// Header stamp, ns, for `TwistStamped`.
        stamp_ns: Option<i64>,
        /// `linear.x`.
        linear_x: f64,
        /// `angular.z`.
        angular_z: f64,
    },
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Offset that CDR alignment is relative to (after the encapsulation header).
    origin: usize,
    wire: Wire,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8], wire: Wire) -> Result<Self, MsgError> {
        match wire {
            Wire::Ros1 => Ok(Cursor {
                buf,
                pos: 0,
                origin: 0,
                wire,
            }),
            Wire::Cdr => match buf.get(..4) {
                // CDR_LE and PL_CDR_LE; big-endian CDR is not written by any ROS 2 RMW in use.
                Some([0, 1, _, _]) | Some([0, 3, _, _]) => Ok(Cursor {
                    buf,
                    pos: 4,
                    origin: 4,
                    wire,
                }),
                Some(h) => Err(MsgError::Encapsulation([h[0], h[1]])),
                None => Err(MsgError::Short {
                    field: "encapsulation",
                    need: 4,
                    have: buf.len(),
                }),
            },
        }
    }

    fn align(&mut self, n: usize) {
        if self.wire == Wire::Cdr {
            let rel = self.pos - self.origin;
            self.pos = self.origin + rel.div_ceil(n) * n;
        }
    }

    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], MsgError> {
        let have = self.buf.len().saturating_sub(self.pos);
        if n > have {
            return Err(MsgError::Short {
                field,
                need: n,
                have,
            });
        }
        let out = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], MsgError> {
        self.align(N);
        let mut out = [0; N];
        out.copy_from_slice(self.take(field, N)?);
        Ok(out)
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, MsgError> {
        Ok(self.take(field, 1)?[0])
    }
    fn u32(&mut self, field: &'static str) -> Result<u32, MsgError> {
        self.array::<4>(field).map(u32::from_le_bytes)
    }
    fn i32(&mut self, field: &'static str) -> Result<i32, MsgError> {
        self.array::<4>(field).map(i32::from_le_bytes)
    }
    fn f64(&mut self, field: &'static str) -> Result<f64, MsgError> {
        self.array::<8>(field).map(f64::from_le_bytes)
    }

    /// A sequence length, checked against the bytes left for `elem`-byte elements.
    fn len(&mut self, field: &'static str, elem: usize) -> Result<usize, MsgError> {
        let n = self.u32(field)? as usize;
        let have = self.buf.len().saturating_sub(self.pos);
        if n.saturating_mul(elem) > have {
            return Err(MsgError::Short {
                field,
                need: n.saturating_mul(elem),
                have,
            });
        }
        Ok(n)
    }

    fn string(&mut self, field: &'static str) -> Result<&'a str, MsgError> {
        let n = self.len(field, 1)?;
        let mut bytes = self.take(field, n)?;
        if self.wire == Wire::Cdr {
            bytes = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        }
        std::str::from_utf8(bytes).map_err(|_| MsgError::Utf8(field))
    }

    fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], MsgError> {
        let n = self.len(field, 1)?;
        self.take(field, n)
    }

    fn f32_seq(&mut self, field: &'static str) -> Result<Vec<f32>, MsgError> {
        let n = self.len(field, 4)?;
        self.align(4);
        let raw = self.take(field, n * 4)?;
        Ok(raw
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// `std_msgs/Header`, returning the stamp in ns.
    fn header(&mut self) -> Result<i64, MsgError> {
        let (sec, nsec) = match self.wire {
            Wire::Ros1 => {
                self.u32("header.seq")?;
                (
                    self.u32("header.stamp.secs")? as i64,
                    self.u32("header.stamp.nsecs")? as i64,
                )
            }
            Wire::Cdr => (
                self.i32("header.stamp.sec")? as i64,
                self.u32("header.stamp.nanosec")? as i64,
            ),
        };
        self.string("header.frame_id")?;
        Ok(sec * 1_000_000_000 + nsec)
    }
}

/// Decodes `sensor_msgs/Image`.
pub fn image(buf: &[u8], wire: Wire) -> Result<ImageMsg<'_>, MsgError> {
    let mut c = Cursor::new(buf, wire)?;
    let stamp_ns = c.header()?;
    let height = c.u32("height")?;
    let width = c.u32("width")?;
    let encoding = c.string("encoding")?;
    let is_bigendian = c.u8("is_bigendian")? != 0;
    let step = c.u32("step")?;
    let data = c.bytes("data")?;
    Ok(ImageMsg {
        stamp_ns,
        height,
        width,
        encoding,
        is_bigendian,
        step,
        data,
    })
}

/// Decodes `sensor_msgs/CompressedImage`.
pub fn compressed_image(buf: &[u8], wire: Wire) -> Result<CompressedImageMsg<'_>, MsgError> {
    let mut c = Cursor::new(buf, wire)?;
    let stamp_ns = c.header()?;
    let format = c.string("format")?;
    let data = c.bytes("data")?;
    Ok(CompressedImageMsg {
        stamp_ns,
        format,
        data,
    })
}

/// Decodes a Joy, Twist or TwistStamped message.
pub fn action(buf: &[u8], wire: Wire, kind: MsgKind) -> Result<ActionMsg, MsgError> {
    let mut c = Cursor::new(buf, wire)?;
    let twist = |c: &mut Cursor<'_>, stamp_ns| -> Result<ActionMsg, MsgError> {
        let linear_x = c.f64("linear.x")?;
        c.f64("linear.y")?;
        c.f64("linear.z")?;
        c.f64("angular.x")?;
        c.f64("angular.y")?;
        let angular_z = c.f64("angular.z")?;
        Ok(ActionMsg::Twist {
            stamp_ns,
            linear_x,
            angular_z,
        })
    };
    match kind {
        MsgKind::Joy => {
            let stamp_ns = c.header()?;
            Ok(ActionMsg::Joy {
                stamp_ns,
                axes: c.f32_seq("axes")?,
            })
        }
        MsgKind::Twist => twist(&mut c, None),
        MsgKind::TwistStamped => {
            let stamp = c.header()?;
            twist(&mut c, Some(stamp))
        }
        MsgKind::Image | MsgKind::CompressedImage => Err(MsgError::NotAnAction),
    }
}

/// Serialises messages as ROS 2 CDR (little-endian), for the logs qbc writes itself
/// (examples, tests and the simulator).
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A message buffer with the CDR_LE encapsulation header.
    pub fn new() -> Self {
        CdrWriter {
            buf: vec![0, 1, 0, 0],
        }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    /// `uint32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `int32`.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `uint8`.
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }
    /// `float64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// `string` (NUL-terminated, length includes the NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
        self
    }
    /// `float32[]`.
    pub fn f32_seq(&mut self, v: &[f32]) -> &mut Self {
        self.u32(v.len() as u32);
        v.iter()
            .for_each(|x| self.buf.extend_from_slice(&x.to_le_bytes()));
        self
    }
    /// `std_msgs/Header` with a stamp in ns.
    pub fn header(&mut self, stamp_ns: i64, frame_id: &str) -> &mut Self {
        self.i32(stamp_ns.div_euclid(1_000_000_000) as i32)
            .u32(stamp_ns.rem_euclid(1_000_000_000) as u32)
            .string(frame_id)
    }
    /// The finished message.
    pub fn finish(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.buf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_round_trip_of_every_type() {
        let jpeg = [0xff, 0xd8, 1, 2, 3];
        let m = CdrWriter::new()
            .header(1_500_000_123, "cam")
            .string("jpeg")
            .bytes(&jpeg)
            .finish();
        let c = compressed_image(&m, Wire::Cdr).expect("compressed");
        assert_eq!(
            (c.stamp_ns, c.format, c.data),
            (1_500_000_123, "jpeg", &jpeg[..])
        );

        let px = [9u8; 12];
        let m = CdrWriter::new()
            .header(7, "cam")
            .u32(2)
            .u32(2)
            .string("rgb8")
            .u8(0)
            .u32(6)
            .bytes(&px)
            .finish();
        let i = image(&m, Wire::Cdr).expect("image");
        assert_eq!(
            (i.height, i.width, i.encoding, i.step, i.data.len()),
            (2, 2, "rgb8", 6, 12)
        );

        let m = CdrWriter::new()
            .header(3, "")
            .f32_seq(&[0.25, -0.5])
            .u32(0)
            .finish();
        assert_eq!(
            action(&m, Wire::Cdr, MsgKind::Joy).expect("joy"),
            ActionMsg::Joy {
                stamp_ns: 3,
                axes: vec![0.25, -0.5]
            }
        );

        let mut w = CdrWriter::new();
        w.f64(0.4).f64(0.0).f64(0.0).f64(0.0).f64(0.0).f64(-0.3);
        let m = w.finish();
        assert_eq!(
            action(&m, Wire::Cdr, MsgKind::Twist).expect("twist"),
            ActionMsg::Twist {
                stamp_ns: None,
                linear_x: 0.4,
                angular_z: -0.3
            }
        );
    }

    #[test]
    fn ros1_joy_has_seq_and_no_terminator() {
        let mut m = Vec::new();
        m.extend_from_slice(&5u32.to_le_bytes()); // seq
        m.extend_from_slice(&2u32.to_le_bytes()); // secs
        m.extend_from_slice(&10u32.to_le_bytes()); // nsecs
        m.extend_from_slice(&1u32.to_le_bytes());
        m.push(b'f');
        m.extend_from_slice(&2u32.to_le_bytes());
        m.extend_from_slice(&0.5f32.to_le_bytes());
        m.extend_from_slice(&1.0f32.to_le_bytes());
        m.extend_from_slice(&0u32.to_le_bytes());
        let a = action(&m, Wire::Ros1, MsgKind::Joy).expect("joy");
        assert_eq!(
            a,
            ActionMsg::Joy {
                stamp_ns: 2_000_000_010,
                axes: vec![0.5, 1.0]
            }
        );
    }

    #[test]
    fn lengths_beyond_the_buffer_are_errors_not_allocations() {
        let m = CdrWriter::new().header(0, "").u32(u32::MAX).finish();
        assert!(matches!(
            action(&m, Wire::Cdr, MsgKind::Joy),
            Err(MsgError::Short { .. })
        ));
        assert!(compressed_image(&[0, 1, 0, 0, 255, 255, 255, 255], Wire::Cdr).is_err());
        assert!(image(&[], Wire::Ros1).is_err());
        assert!(
            MsgKind::from_type("sensor_msgs/msg/CompressedImage") == Some(MsgKind::CompressedImage)
        );
    }
}

#[cfg(test)]
mod fuzz {
    use super::*;

    /// Random payloads through every decoder, both wire formats: errors, never panics.
    #[test]
    fn random_payloads_never_panic() {
        let mut rng = crate::testutil::XorShift(0xdead_beef_cafe_f00d);
        let mut buf = Vec::new();
        for round in 0..20_000 {
            let x = rng.next();
            buf.clear();
            buf.extend((0..(x % 96) as usize).map(|i| (x >> (i % 56)) as u8));
            if round % 2 == 0 && buf.len() >= 2 {
                buf[0] = 0;
                buf[1] = 1;
            }
            for wire in [Wire::Ros1, Wire::Cdr] {
                let _ = image(&buf, wire);
                let _ = compressed_image(&buf, wire);
                for kind in [MsgKind::Joy, MsgKind::Twist, MsgKind::TwistStamped] {
                    let _ = action(&buf, wire, kind);
                }
            }
        }
    }
}
