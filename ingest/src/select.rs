//! Which topic is the camera and which the joystick: command-line choice, else DESIGN.md §4's
//! preference lists, else the only topic of the kind; anything else is an error listing them.

use std::path::Path;

use crate::container::Topic;
use crate::error::{Error, Result};
use crate::msg::MsgKind;

/// Image topics in order of preference: raw before compressed.
const IMAGE_PREFERRED: [&str; 4] = [
    "/camera/camera/color/image_raw",
    "/camera/color/image_raw",
    "/camera/camera/color/image_raw/compressed",
    "/camera/color/image_raw/compressed",
];
/// Action topics in order of preference (a Joy on another name comes before `/cmd_vel`).
const JOY_PREFERRED: [&str; 2] = ["/whill/states/joy", "/whill/controller/joy"];
const TWIST_PREFERRED: &str = "/cmd_vel";

/// A chosen topic and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    /// The topic.
    pub topic: Topic,
    /// Its kind.
    pub kind: MsgKind,
    /// Why it was chosen.
    pub reason: String,
}

fn listing(topics: &[Topic]) -> Vec<String> {
    topics
        .iter()
        .map(|t| format!("{} [{}]", t.name, t.msg_type))
        .collect()
}

fn named(
    path: &Path,
    topics: &[Topic],
    name: &str,
    ok: fn(MsgKind) -> bool,
    what: &str,
) -> Result<Choice> {
    let t = topics
        .iter()
        .find(|t| t.name == name)
        .ok_or_else(|| Error::BadTopic {
            path: path.into(),
            topic: name.into(),
            message: format!("not in the log (topics: {})", listing(topics).join(", ")),
        })?;
    match t.kind() {
        Some(kind) if ok(kind) => Ok(Choice {
            topic: t.clone(),
            kind,
            reason: format!("named by --{what}-topic"),
        }),
        _ => Err(Error::BadTopic {
            path: path.into(),
            topic: name.into(),
            message: format!("type {} is not a supported {what} type", t.msg_type),
        }),
    }
}

/// One step of a preference list: topics of a fitting kind, by name (`names`), or the only
/// fitting topic when `names` is empty.
struct Tier {
    names: &'static [&'static str],
    fits: fn(MsgKind) -> bool,
    label: &'static str,
}

fn pick(path: &Path, topics: &[Topic], what: &'static str, tiers: &[Tier]) -> Result<Choice> {
    for tier in tiers {
        let fitting: Vec<(&Topic, MsgKind)> = topics
            .iter()
            .filter_map(|t| t.kind().filter(|k| (tier.fits)(*k)).map(|k| (t, k)))
            .collect();
        let chosen = if tier.names.is_empty() {
            match fitting.as_slice() {
                [] => None,
                [(t, kind)] => Some((*t, *kind, format!("the only {} topic", tier.label))),
                many => {
                    if let Some((t, kind, reason)) = raw_of_one_camera(many) {
                        return Ok(Choice {
                            topic: t.clone(),
                            kind,
                            reason,
                        });
                    }
                    let topics: Vec<Topic> = many.iter().map(|(t, _)| (*t).clone()).collect();
                    return Err(Error::AmbiguousTopic {
                        path: path.into(),
                        what,
                        candidates: listing(&topics),
                    });
                }
            }
        } else {
            tier.names.iter().find_map(|name| {
                let (t, kind) = fitting.iter().find(|(t, _)| t.name == *name)?;
                Some((*t, *kind, format!("preferred {} topic name", tier.label)))
            })
        };
        if let Some((topic, kind, reason)) = chosen {
            return Ok(Choice {
                topic: topic.clone(),
                kind,
                reason,
            });
        }
    }
    Err(Error::NoTopic {
        path: path.into(),
        what,
        candidates: listing(topics),
    })
}

/// When `fitting` is one camera published through image_transport — a raw `sensor_msgs/Image`
/// topic `X` and its transports `X/compressed`, `X/theora`, … — the raw one (DESIGN §4:
/// raw before compressed), with the reason naming the others.
fn raw_of_one_camera<'a>(fitting: &[(&'a Topic, MsgKind)]) -> Option<(&'a Topic, MsgKind, String)> {
    let (raw, kind) = *fitting.iter().find(|(_, k)| *k == MsgKind::Image)?;
    let transport = |t: &Topic| {
        t.name
            .strip_prefix(raw.name.as_str())
            .and_then(|rest| rest.strip_prefix('/'))
            .is_some_and(|rest| !rest.is_empty() && !rest.contains('/'))
    };
    let others: Vec<&str> = fitting
        .iter()
        .filter(|(t, _)| t.name != raw.name)
        .map(|(t, _)| t.name.as_str())
        .collect();
    if !fitting
        .iter()
        .all(|(t, _)| t.name == raw.name || transport(t))
    {
        return None;
    }
    Some((
        raw,
        kind,
        format!(
            "the raw topic of one camera, also published through image_transport as {}",
            others.join(", ")
        ),
    ))
}

/// Chooses the image topic.
pub fn image(path: &Path, topics: &[Topic], named_topic: Option<&str>) -> Result<Choice> {
    if let Some(name) = named_topic {
        return named(path, topics, name, MsgKind::is_image, "image");
    }
    pick(
        path,
        topics,
        "image",
        &[
            Tier {
                names: &IMAGE_PREFERRED,
                fits: MsgKind::is_image,
                label: "camera",
            },
            Tier {
                names: &[],
                fits: MsgKind::is_image,
                label: "image",
            },
        ],
    )
}

/// Chooses the action topic.
pub fn action(path: &Path, topics: &[Topic], named_topic: Option<&str>) -> Result<Choice> {
    if let Some(name) = named_topic {
        return named(path, topics, name, MsgKind::is_action, "action");
    }
    let joy = |k: MsgKind| k == MsgKind::Joy;
    let twist = |k: MsgKind| matches!(k, MsgKind::Twist | MsgKind::TwistStamped);
    pick(
        path,
        topics,
        "action",
        &[
            Tier {
                names: &JOY_PREFERRED,
                fits: joy,
                label: "joystick",
            },
            Tier {
                names: &[],
                fits: joy,
                label: "Joy",
            },
            Tier {
                names: &[TWIST_PREFERRED],
                fits: twist,
                label: "velocity",
            },
            Tier {
                names: &[],
                fits: twist,
                label: "Twist",
            },
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Wire;

    fn t(name: &str, ty: &str) -> Topic {
        Topic {
            name: name.into(),
            msg_type: ty.into(),
            wire: Some(Wire::Cdr),
        }
    }

    #[test]
    fn raw_is_preferred_over_compressed_and_joy_over_cmd_vel() {
        let topics = vec![
            t(
                "/camera/camera/color/image_raw/compressed",
                "sensor_msgs/msg/CompressedImage",
            ),
            t("/camera/camera/color/image_raw", "sensor_msgs/msg/Image"),
            t("/cmd_vel", "geometry_msgs/msg/Twist"),
            t("/joy", "sensor_msgs/msg/Joy"),
        ];
        let p = Path::new("x.mcap");
        assert_eq!(
            image(p, &topics, None).expect("image").topic.name,
            "/camera/camera/color/image_raw"
        );
        assert_eq!(action(p, &topics, None).expect("action").topic.name, "/joy");
        assert_eq!(
            action(p, &topics, Some("/cmd_vel")).expect("named").kind,
            MsgKind::Twist
        );
    }

    #[test]
    fn one_camera_through_image_transport_is_its_raw_topic() {
        let p = Path::new("x.mcap");
        let topics = vec![
            t("/image/compressed", "sensor_msgs/msg/CompressedImage"),
            t("/image", "sensor_msgs/msg/Image"),
            t("/image/theora", "sensor_msgs/msg/CompressedImage"),
        ];
        let c = image(p, &topics, None).expect("one camera");
        assert_eq!(c.topic.name, "/image");
        assert!(
            c.reason.contains("/image/compressed, /image/theora"),
            "{}",
            c.reason
        );
        // Two cameras, or a deeper topic that is not a transport, stay ambiguous.
        for extra in ["/image2", "/image/left/compressed"] {
            let mut two = topics.clone();
            two.push(t(extra, "sensor_msgs/msg/CompressedImage"));
            assert!(image(p, &two, None).is_err(), "{extra}");
        }
        // Compressed alone has no raw topic to prefer.
        let compressed = vec![
            t("/a/compressed", "sensor_msgs/msg/CompressedImage"),
            t("/b/compressed", "sensor_msgs/msg/CompressedImage"),
        ];
        assert!(image(p, &compressed, None).is_err());
    }

    #[test]
    fn ambiguity_lists_the_candidates() {
        let topics = vec![
            t("/a", "sensor_msgs/msg/Image"),
            t("/b", "sensor_msgs/msg/Image"),
            t("/tf", "tf2_msgs/msg/TFMessage"),
        ];
        let e = image(Path::new("x.mcap"), &topics, None)
            .expect_err("ambiguous")
            .to_string();
        assert!(
            e.contains("/a") && e.contains("/b") && !e.contains("/tf"),
            "{e}"
        );
        let e = action(Path::new("x.mcap"), &topics, None)
            .expect_err("none")
            .to_string();
        assert!(e.contains("no action topic") && e.contains("/tf"), "{e}");
    }
}
