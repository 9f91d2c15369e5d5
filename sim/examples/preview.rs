//! Renders what the camera sees along one pattern's route, for a look at the course:
//! `cargo run --release -p qbc-sim --example preview -- OUT_DIR [PATTERN]` writes
//! `OUT_DIR/<pattern>-<metres before the line>.png` every 2 m from the start to past the line.

use qbc_sim::course::{Course, Pattern};
use qbc_sim::render::{Camera, render};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().ok_or("usage: preview OUT_DIR [PATTERN]")?);
    let name = args.next().unwrap_or_else(|| "ccw-0".into());
    let pattern = Pattern::parse(&name).ok_or(format!("no pattern {name:?}"))?;
    std::fs::create_dir_all(&out)?;
    let course = Course::new(0);
    let route = course.route(pattern);
    let camera = Camera::default();
    let mut s = 0.0;
    while s < route.line_s + 3.0 {
        let (p, q) = (route.at(s), route.at(s + 0.5));
        let heading = (q[1] - p[1]).atan2(q[0] - p[0]);
        let frame = render(&course, &camera, p, heading, 1.0);
        let file = out.join(format!("{name}-{:+05.1}.png", route.line_s - s));
        image::save_buffer(
            &file,
            &frame.rgb,
            camera.width,
            camera.height,
            image::ColorType::Rgb8,
        )?;
        println!("{} sign {:?}", file.display(), frame.sign_box);
        s += 2.0;
    }
    Ok(())
}
