//! `medzone preview` on builtins whose geometry is known: the pixel
//! classes of slices (against the torus' closed form and its medial axis,
//! the core circle, and against the grids' own values), the shaded view,
//! contact sheets, deterministic PNG bytes, and bad input (one error line,
//! exit status 2).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use medzone::preview::slice::{self, Axis, Position, SliceSpec, AXIS, BACKGROUND, SOLID, ZONE};
use medzone::preview::{shade, sheet, Image};
use medzone::vdb::{read_file, GridClass};

fn medzone(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medzone")).args(args).current_dir(cwd).output().expect("spawning medzone")
}

fn ok(out: &Output) {
    assert!(out.status.success(), "medzone failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// Exit status 2 and exactly one `error:` line mentioning `expect`.
fn fails(args: &[&str], cwd: &Path, expect: &str) {
    let out = medzone(args, cwd);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: {err}");
    assert!(lines[0].starts_with("error: ") && lines[0].contains(expect), "{args:?}: {err}");
}

fn decode(path: &Path) -> Image {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight));
    buf.truncate(info.buffer_size());
    Image { width: info.width, height: info.height, rgb: buf }
}

/// Torus R = 1, r = 0.35 at 40 voxels along x, γ = 0.1 and 1: `t_0001.vdb`,
/// `t_0002.vdb`; and the soccer ball's level set alone, `ball.vdb`.
fn files() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        ok(&medzone(&["run", "builtin:torus", "-r", "40", "--gamma", "0.1,1", "-o", "t.vdb", "-q"], d.path()));
        ok(&medzone(&["sdf", "builtin:soccer-ball", "-r", "32", "-o", "ball.vdb", "-q"], d.path()));
        d
    })
    .path()
}

const R: f64 = 1.0;
const TUBE: f64 = 0.35;

/// The middle z slice of `name` through the library, and its frame.
fn library_slice(name: &str) -> (Image, slice::Frame, PathBuf) {
    let path = files().join(name);
    let file = read_file(&path).unwrap();
    let spec = SliceSpec { axis: Axis::Z, position: Position::Middle, scale: Some(3) };
    let (img, frame) = slice::render(&file, &path, &spec, None, None).unwrap();
    (img, frame, path)
}

#[test]
fn torus_slices_show_solid_zone_and_axis_where_they_are() {
    let d = files();
    for (name, gamma) in [("t_0001.vdb", 0.1), ("t_0002.vdb", 1.0)] {
        let (img, frame, path) = library_slice(name);
        // The binary writes the same picture.
        let png = d.join(format!("{name}.png"));
        ok(&medzone(&["preview", name, "--scale", "3", "-o", png.to_str().unwrap(), "-q"], d));
        assert_eq!(decode(&png), img, "{name}");

        let file = read_file(&path).unwrap();
        let grid = |n: &str| file.grids.iter().find(|g| g.info.name == n).unwrap();
        let (df, mz, ma) = (grid("df"), grid("mz"), grid("ma"));
        assert_eq!((df.info.class, mz.info.class), (Some(GridClass::LevelSet), Some(GridClass::LevelSet)));
        let h = df.info.transform.scale[0];
        assert_eq!(frame.index, 0, "the middle z slice of a torus about the origin");
        let mut counts = [0usize; 4];
        for y in (0..img.height).step_by(3) {
            for x in (0..img.width).step_by(3) {
                let c = frame.voxel_at(x, y);
                let px = img.pixel(x, y);
                // The pixel's class is the grids' at its voxel.
                let inside = |g: &medzone::vdb::ReadGrid| g.tree.as_ref().unwrap().get(c) < 0.0;
                let want = if ma.tree.as_ref().unwrap().probe(c).active() {
                    AXIS
                } else if inside(mz) {
                    ZONE
                } else if inside(df) {
                    SOLID
                } else {
                    BACKGROUND
                };
                assert_eq!(px, want, "{name} voxel {c:?}");
                // And the closed form: distance from the core circle.
                let (wx, wy) = (c[0] as f64 * h, c[1] as f64 * h);
                let tube = ((wx * wx + wy * wy).sqrt() - R).abs();
                match px {
                    BACKGROUND => assert!(tube > TUBE - h, "{name}: {c:?} outside at {tube}"),
                    AXIS => assert!(tube < 1.5 * h, "{name}: medial axis voxel {c:?} at {tube} from the core circle"),
                    _ => assert!(tube < TUBE + h, "{name}: {c:?} inside at {tube}"),
                }
                counts[[BACKGROUND, SOLID, ZONE, AXIS].iter().position(|&k| k == px).unwrap()] += 1;
            }
        }
        // The hole in the middle is background, the corners too.
        assert_eq!(img.pixel(frame.pixel_of([0, 0, 0]).unwrap().0, frame.pixel_of([0, 0, 0]).unwrap().1), BACKGROUND);
        assert_eq!(img.pixel(0, 0), BACKGROUND);
        // The core circle crosses the +x axis: an axis voxel there.
        let on_axis = (0..3).map(|k| (R / h).floor() as i32 - 1 + k).any(|i| {
            let (x, y) = frame.pixel_of([i, 0, 0]).unwrap();
            img.pixel(x, y) == AXIS
        });
        assert!(on_axis, "{name}: no medial-axis pixel where the core circle crosses +x");
        // Halfway between the core circle and the outer surface: the zone
        // at γ = 1, the solid alone at γ = 0.1.
        let (x, y) = frame.pixel_of([((R + TUBE / 2.0) / h).round() as i32, 0, 0]).unwrap();
        assert_eq!(img.pixel(x, y), if gamma == 1.0 { ZONE } else { SOLID }, "{name}");
        assert!(counts.iter().all(|&n| n > 0) || gamma == 1.0, "{name}: {counts:?}");
    }
}

#[test]
fn other_axes_and_positions() {
    let d = files();
    let file = read_file(&d.join("t_0002.vdb")).unwrap();
    let p = d.join("t_0002.vdb");
    let h = file.grids[0].info.transform.scale[0];
    // An x slice through x = 1 (the tube's cross-section, a disc): y to the
    // right and z up, the axis voxel in the middle of the disc.
    let spec = SliceSpec::parse("x=1.0", Some(2)).unwrap();
    let (img, frame) = slice::render(&file, &p, &spec, None, None).unwrap();
    assert_eq!(frame.index, (1.0 / h).round() as i32);
    let (x, y) = frame.pixel_of([0, 0, 0]).unwrap();
    assert_ne!(img.pixel(x, y), BACKGROUND);
    let (x, y) = frame.pixel_of([0, 0, (TUBE / h) as i32 + 2]).unwrap();
    assert_eq!(img.pixel(x, y), BACKGROUND, "above the tube");
    // By index, the same slice.
    let by_index = SliceSpec::parse(&format!("x={}", frame.index), Some(2)).unwrap();
    assert_eq!(slice::render(&file, &p, &by_index, None, None).unwrap().0, img);
    // One grid alone, in the solid's colour: the medial axis's voxels.
    let (img, frame) = slice::render(&file, &p, &SliceSpec::parse("z", Some(1)).unwrap(), Some("ma"), None).unwrap();
    let ma = file.grids.iter().find(|g| g.info.name == "ma").unwrap().tree.as_ref().unwrap();
    for y in 0..img.height {
        for x in 0..img.width {
            let c = frame.voxel_at(x, y);
            assert_eq!(img.pixel(x, y) == SOLID, ma.probe(c).active(), "{c:?}");
        }
    }
}

#[test]
fn shaded_ball_is_bright_in_the_middle() {
    let d = files();
    ok(&medzone(&["preview", "ball.vdb", "--shade", "--size", "96", "-o", "ball.png", "-q"], d));
    let img = decode(&d.join("ball.png"));
    assert_eq!((img.width, img.height), (96, 96));
    for (x, y) in [(0, 0), (95, 0), (0, 95), (95, 95)] {
        assert_eq!(img.pixel(x, y), shade::BACKGROUND);
    }
    let lum = |c: [u8; 3]| c.iter().map(|&v| v as u32).sum::<u32>();
    let centre = img.pixel(48, 48);
    assert_ne!(centre, shade::BACKGROUND);
    assert!(lum(centre) > 3 * 150, "{centre:?}");
    // Grey: the file has no `mz`, so its `df` is shaded.
    assert!(centre[0] == centre[1] && centre[1] == centre[2], "{centre:?}");
    // The same bytes again, and the library's picture.
    let first = std::fs::read(d.join("ball.png")).unwrap();
    ok(&medzone(&["preview", "ball.vdb", "--shade", "--size", "96", "-o", "ball2.png", "-q"], d));
    assert_eq!(first, std::fs::read(d.join("ball2.png")).unwrap());
}

#[test]
fn a_family_makes_one_contact_sheet() {
    let d = files();
    // The family's name stands for its members.
    ok(&medzone(&["preview", "t.vdb", "--scale", "3", "-o", "sheet.png", "-q"], d));
    ok(&medzone(&["preview", "t_0001.vdb", "t_0002.vdb", "--scale", "3", "-o", "sheet2.png", "-q"], d));
    let bytes = std::fs::read(d.join("sheet.png")).unwrap();
    assert_eq!(bytes, std::fs::read(d.join("sheet2.png")).unwrap());
    let sheet_img = decode(&d.join("sheet.png"));
    let (a, ..) = library_slice("t_0001.vdb");
    let (b, ..) = library_slice("t_0002.vdb");
    let caption = sheet::CAPTION;
    assert_eq!((sheet_img.width, sheet_img.height), (2 * a.width + sheet::GAP, caption + a.height));
    // Each panel is its member's picture, below a caption with its γ.
    for (k, (panel, text)) in [(a, "gamma = 0.10"), (b, "gamma = 1.00")].iter().enumerate() {
        let x0 = k as u32 * (panel.width + sheet::GAP);
        for y in 0..panel.height {
            for x in 0..panel.width {
                assert_eq!(sheet_img.pixel(x0 + x, caption + y), panel.pixel(x, y), "panel {k} at {x}, {y}");
            }
        }
        let (lx, ly, lw, lh) = sheet::label_box(text);
        let mut label_pixels = 0;
        for y in 0..caption {
            for x in 0..panel.width {
                let c = sheet_img.pixel(x0 + x, y);
                if x >= lx && x < lx + lw && y >= ly && y < ly + lh {
                    label_pixels += (c == sheet::LABEL_COLOUR) as u32;
                } else {
                    assert_eq!(c, sheet::GAP_COLOUR, "caption {k} at {x}, {y}");
                }
            }
        }
        assert!(label_pixels > 50, "panel {k}: label {text:?} not drawn");
    }
    // A shaded sheet: two panels of the requested size.
    ok(&medzone(&["preview", "t.vdb", "--shade", "--size", "48", "-o", "shaded.png", "-q"], d));
    let s = decode(&d.join("shaded.png"));
    assert_eq!((s.width, s.height), (2 * 48 + sheet::GAP, caption + 48));
}

#[test]
fn bad_input_is_one_error_line() {
    let d = files();
    std::fs::write(d.join("text.vdb"), "not a vdb file\n").unwrap();
    let whole = std::fs::read(d.join("t_0001.vdb")).unwrap();
    std::fs::write(d.join("cut.vdb"), &whole[..whole.len() / 2]).unwrap();
    fails(&["preview", "missing.vdb", "-o", "x.png"], d, "no such file");
    fails(&["preview", "text.vdb", "-o", "x.png"], d, "not a VDB file");
    fails(&["preview", "cut.vdb", "-o", "x.png"], d, "cut.vdb");
    fails(&["preview", "t_0001.vdb", "--grid", "nope", "-o", "x.png"], d, "no grid nope");
    fails(&["preview", "t_0001.vdb", "--slice", "w", "-o", "x.png"], d, "--slice");
    fails(&["preview", "t_0001.vdb", "--slice", "z=1000", "-o", "x.png"], d, "outside");
    fails(&["preview", "t_0001.vdb", "--slice", "z=nan.", "-o", "x.png"], d, "--slice");
    fails(&["preview", "t_0001.vdb", "--shade", "--grid", "ma", "-o", "x.png"], d, "not a level set");
    fails(&["preview", "t_0001.vdb", "--shade", "--size", "0", "-o", "x.png"], d, "--size");
    fails(&["preview", "t_0001.vdb", "--shade", "--slice", "x", "-o", "x.png"], d, "--slice");
    fails(&["preview", "t_0001.vdb", "-o", "t_0001.vdb"], d, "t_0001.vdb");
    assert!(!d.join("x.png").exists());
}
