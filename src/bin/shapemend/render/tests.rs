use std::f32::consts::PI;

use super::*;

fn sphere(centre: Vec3, radius: f32) -> Mesh {
    Mesh::icosphere(centre, radius, 4)
}

fn covered(image: &RgbImage) -> usize {
    image.colours().filter(|&c| c != BACKGROUND).count()
}

/// True when `pixel` is a shade of `base`: every channel the same fraction of the base's.
fn is_shade_of(pixel: [u8; 3], base: [u8; 3]) -> bool {
    let brightest = (0..3).max_by_key(|&i| base[i]).unwrap();
    let factor = f32::from(pixel[brightest]) / f32::from(base[brightest]);
    factor > 0.2 && (0..3).all(|i| (f32::from(pixel[i]) - factor * f32::from(base[i])).abs() <= 1.5)
}

#[test]
fn a_sphere_covers_pi_r_squared_in_every_standard_view() {
    let radius = 0.4;
    let mesh = sphere(Vec3::new(0.3, -0.2, 0.1), radius);
    let parts = [(mesh.clone(), RESTORATION_COLOUR)];
    for view in View::standard(UpAxis::Y) {
        let image = render_image(&parts, &[view], 240, 200).unwrap();
        let camera = Camera::framing(&view, &mesh.bbox(), 240, 200).unwrap();
        let expected = PI * (radius * camera.pixels_per_unit).powi(2);
        let found = covered(&image) as f32;
        assert!(
            (found / expected - 1.0).abs() < 0.03,
            "{view:?}: {found} pixels, π r² = {expected}"
        );
        // Framed: the disc's pixels are centred in the cell.
        let (mut sx, mut sy, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for y in 0..image.height {
            for x in 0..image.width {
                if image.pixel(x, y) != Some(BACKGROUND) {
                    sx += f64::from(x) + 0.5;
                    sy += f64::from(y) + 0.5;
                    n += 1.0;
                }
            }
        }
        assert!((sx / n - 120.0).abs() < 1.0 && (sy / n - 100.0).abs() < 1.0);
    }
}

#[test]
fn two_parts_get_their_own_colours() {
    let left = sphere(Vec3::new(-0.5, 0.0, 0.0), 0.3);
    let right = sphere(Vec3::new(0.5, 0.0, 0.0), 0.3);
    let parts = [(left, FRACTURED_GREY), (right, RESTORATION_COLOUR)];
    let image = render_image(&parts, &[View::front(UpAxis::Y)], 300, 150).unwrap();
    let (mut grey, mut orange, mut other) = (0, 0, 0);
    for y in 0..image.height {
        for x in 0..image.width {
            let c = image.pixel(x, y).unwrap();
            if c == BACKGROUND {
                continue;
            }
            if is_shade_of(c, FRACTURED_GREY) {
                grey += 1;
                assert!(x < 150, "grey at column {x}");
            } else if is_shade_of(c, RESTORATION_COLOUR) {
                orange += 1;
                assert!(x >= 150, "orange at column {x}");
            } else {
                other += 1;
            }
        }
    }
    assert!(grey > 2000 && orange > 2000, "{grey} grey, {orange} orange");
    assert!(
        (grey as f64 / orange as f64 - 1.0).abs() < 0.02,
        "{grey} vs {orange}"
    );
    assert_eq!(other, 0);
}

#[test]
fn the_nearer_surface_hides_the_farther_one() {
    // A small sphere in front (+Z) of a big one: the front view shows it, the view from behind
    // does not.
    let big = sphere(Vec3::ZERO, 0.5);
    let small = sphere(Vec3::new(0.0, 0.0, 0.7), 0.15);
    let parts = [(small, RESTORATION_COLOUR), (big, FRACTURED_GREY)];
    let front = render_image(&parts, &[View::front(UpAxis::Y)], 100, 100).unwrap();
    assert!(is_shade_of(
        front.pixel(50, 50).unwrap(),
        RESTORATION_COLOUR
    ));
    let behind = View {
        toward_camera: -Vec3::Z,
        up: Vec3::Y,
    };
    let back = render_image(&parts, &[behind], 100, 100).unwrap();
    assert!(back.colours().all(|c| !is_shade_of(c, RESTORATION_COLOUR)));
    assert!(is_shade_of(back.pixel(50, 50).unwrap(), FRACTURED_GREY));
}

#[test]
fn views_follow_the_up_axis_and_fill_a_grid() {
    // A small sphere above a big one along the caller's up axis (Z): it is at the top of the
    // front picture, in the centre of the top view.
    let big = sphere(Vec3::ZERO, 0.5);
    let small = sphere(Vec3::new(0.0, 0.0, 0.8), 0.15);
    let parts = [(big, FRACTURED_GREY), (small, RESTORATION_COLOUR)];
    let image = render_image(&parts, &View::standard(UpAxis::Z), 400, 400).unwrap();
    assert_eq!(grid_shape(4), (2, 2));
    let orange_rows = |x0: u32, y0: u32| {
        let rows: Vec<u32> = (y0..y0 + 200)
            .filter(|&y| {
                (x0..x0 + 200).any(|x| is_shade_of(image.pixel(x, y).unwrap(), RESTORATION_COLOUR))
            })
            .collect();
        (rows[0] - y0, rows[rows.len() - 1] - y0)
    };
    // Front (top-left cell) and side (top-right): the small sphere is on top.
    for x0 in [0, 200] {
        let (first, last) = orange_rows(x0, 0);
        assert!(first < 20 && last < 70, "{x0}: rows {first}..{last}");
    }
    // Top view (bottom-left cell): the small sphere hides the big one's centre.
    let (first, last) = orange_rows(0, 200);
    assert!(first > 60 && last < 140, "rows {first}..{last}");
    // Every cell has something in it.
    for (x0, y0) in [(0, 0), (200, 0), (0, 200), (200, 200)] {
        let count = (y0..y0 + 200)
            .flat_map(|y| (x0..x0 + 200).map(move |x| (x, y)))
            .filter(|&(x, y)| image.pixel(x, y) != Some(BACKGROUND))
            .count();
        assert!(count > 5000, "cell at {x0},{y0}: {count}");
    }
    assert_eq!(grid_shape(1), (1, 1));
    assert_eq!(grid_shape(2), (2, 1));
    assert_eq!(grid_shape(3), (2, 2));
    assert_eq!(grid_shape(5), (3, 2));
}

#[test]
fn pictures_are_deterministic_and_round_trip_through_png() {
    let parts = [
        (sphere(Vec3::ZERO, 0.4), FRACTURED_GREY),
        (Mesh::torus(0.5, 0.1, 48, 16), RESTORATION_COLOUR),
    ];
    let views = View::standard(UpAxis::Y);
    let first = render_image(&parts, &views, 256, 192).unwrap();
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| render_image(&parts, &views, 256, 192).unwrap());
    assert_eq!(first, single);

    let path = std::env::temp_dir().join(format!("shapemend-render-{}.png", std::process::id()));
    render_png(&parts, &views, 256, 192, &path).unwrap();
    let decoder = png::Decoder::new(std::io::BufReader::new(File::open(&path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buffer).unwrap();
    assert_eq!((info.width, info.height), (256, 192));
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(&buffer[..info.buffer_size()], &first.pixels[..]);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn unusable_requests_are_refused() {
    let ball = sphere(Vec3::ZERO, 0.5);
    let parts = [(ball.clone(), FRACTURED_GREY)];
    let front = [View::front(UpAxis::Y)];
    assert!(matches!(
        render_image(&parts, &[], 100, 100),
        Err(RenderError::NoViews)
    ));
    assert!(matches!(
        render_image(&parts, &View::standard(UpAxis::Y), 12, 100),
        Err(RenderError::BadSize { .. })
    ));
    assert!(matches!(
        render_image(&[(Mesh::default(), FRACTURED_GREY)], &front, 100, 100),
        Err(RenderError::NothingToDraw)
    ));
    let broken = Mesh {
        positions: vec![[0.0; 3]; 2],
        triangles: vec![[0, 1, 2]],
    };
    assert!(matches!(
        render_image(
            &[(ball.clone(), FRACTURED_GREY), (broken, RESTORATION_COLOUR)],
            &front,
            100,
            100
        ),
        Err(RenderError::InvalidMesh { index: 1, .. })
    ));
    let parallel = View {
        toward_camera: Vec3::Y,
        up: Vec3::Y * 2.0,
    };
    assert!(matches!(
        render_image(&parts, &[front[0], parallel], 100, 100),
        Err(RenderError::BadView { index: 1 })
    ));
    let missing_dir = std::env::temp_dir()
        .join(format!("shapemend-render-missing-{}", std::process::id()))
        .join("picture.png");
    assert!(matches!(
        render_png(&parts, &front, 64, 64, &missing_dir),
        Err(RenderError::Io { .. })
    ));
    // An empty part beside a real one is simply not drawn.
    let with_empty = [
        (Mesh::default(), RESTORATION_COLOUR),
        (ball, FRACTURED_GREY),
    ];
    assert_eq!(
        render_image(&with_empty, &front, 64, 64).unwrap(),
        render_image(&parts, &front, 64, 64).unwrap()
    );
}
