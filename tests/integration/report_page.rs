//! The report page in a real browser: headless Chromium (Debian's `chromium` package) opens the
//! HTML that `coordinator::report::html` writes, from a file and with networking off, and the
//! test checks its screenshot (the window's size, the charts' series colours where the inline
//! SVG and the embedded PNG are drawn) and its DOM (the table's cells, escaped text kept as
//! text).
//!
//! Without /usr/bin/chromium the test says it is skipped and passes, except under CI (the `CI`
//! variable set), where it fails: CI installs the browser (`apt-get install -y chromium`).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use coordinator::report::html::{Block, Page, Section, render};
use coordinator::report::plot::{self, BarChart, BarGroup, LineChart, Series};
use integration::wait_until;

const CHROMIUM: &str = "/usr/bin/chromium";
/// A cold start of Chromium on a loaded machine takes seconds; this is the limit, not the wait.
const LIMIT: Duration = Duration::from_secs(120);
const WINDOW: (u32, u32) = (1200, 900);

/// The browser (`SWEEP_CHROMIUM` overrides its path), or `None` (after saying so) where it is
/// missing outside CI.
fn chromium() -> Option<PathBuf> {
    let path =
        std::env::var_os("SWEEP_CHROMIUM").map_or_else(|| PathBuf::from(CHROMIUM), PathBuf::from);
    if path.is_file() {
        return Some(path);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "{} is missing; CI must install it: apt-get install -y chromium",
        path.display()
    );
    eprintln!(
        "SKIPPED report_page: {} not found. Install Debian's chromium \
         (apt-get install -y chromium) to run this test; under CI it fails instead.",
        path.display()
    );
    None
}

/// Runs headless Chromium on `page` with `extra` flags and a fresh profile; returns its stdout.
fn browse(bin: &Path, dir: &Path, page: &Path, extra: &str, tag: &str) -> String {
    let profile = dir.join(format!("profile-{tag}"));
    let (out, err) = (dir.join(format!("{tag}.stdout")), dir.join(format!("{tag}.stderr")));
    // Output goes to files: the DOM of a page with an embedded PNG overflows a pipe's buffer.
    let mut child = Command::new(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--window-size={},{}", WINDOW.0, WINDOW.1))
        .arg(extra)
        .arg(format!("file://{}", page.display()))
        .stdin(Stdio::null())
        .stdout(File::create(&out).expect("stdout file"))
        .stderr(File::create(&err).expect("stderr file"))
        .spawn()
        .expect("chromium starts");
    let status = wait_until(LIMIT, || child.try_wait().expect("wait on chromium"));
    let stderr = || std::fs::read_to_string(&err).unwrap_or_default();
    let Some(status) = status else {
        // Killing our own child only; its helper processes exit with it.
        child.kill().expect("kill chromium");
        let _ = child.wait();
        panic!("chromium {extra} did not finish within {LIMIT:?}; stderr:\n{}", stderr());
    };
    assert!(status.success(), "chromium {extra} failed ({status}); stderr:\n{}", stderr());
    std::fs::read_to_string(&out).expect("chromium's stdout")
}

/// An RGB(A) PNG decoded to RGB: (width, height, pixels).
fn decode(bytes: &[u8]) -> (u32, u32, Vec<[u8; 3]>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().expect("png");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "screenshot depth");
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("unexpected screenshot colour type {other:?}"),
    };
    let pixels = buf[..info.buffer_size()].chunks(channels).map(|p| [p[0], p[1], p[2]]).collect();
    (info.width, info.height, pixels)
}

/// Takes a screenshot of `page` and returns how many pixels have each of `colours`.
fn screenshot_counts(bin: &Path, dir: &Path, page: &Path, colours: &[[u8; 3]]) -> Vec<usize> {
    let tag = page.file_stem().and_then(|s| s.to_str()).expect("name").to_string();
    let shot = dir.join(format!("{tag}-shot.png"));
    browse(bin, dir, page, &format!("--screenshot={}", shot.display()), &format!("{tag}-shot"));
    let (w, h, pixels) = decode(&std::fs::read(&shot).expect("the screenshot is written"));
    assert_eq!((w, h), WINDOW, "screenshot of {tag} has the window's size");
    let white = pixels.iter().filter(|p| **p == [255, 255, 255]).count();
    assert!(white > pixels.len() / 3, "{tag}: the page's white background shows");
    colours.iter().map(|c| pixels.iter().filter(|p| *p == c).count()).collect()
}

fn charts() -> (LineChart, BarChart) {
    let line = LineChart {
        title: "mIoU against noise ratio".into(),
        x_label: "noise ratio".into(),
        y_label: "mIoU".into(),
        series: vec![
            Series { name: "CE".into(), points: vec![(0.0, 0.62), (0.2, 0.51), (0.4, 0.37)] },
            Series { name: "ours".into(), points: vec![(0.0, 0.63), (0.2, 0.6), (0.4, 0.55)] },
        ],
    };
    let bars = BarChart {
        title: "Per-class IoU".into(),
        y_label: "IoU".into(),
        categories: vec!["car".into(), "road".into(), "vegetation".into()],
        groups: vec![
            BarGroup { name: "CE".into(), values: vec![Some(0.41), Some(0.9), Some(0.7)] },
            BarGroup { name: "ours".into(), values: vec![Some(0.55), None, Some(0.75)] },
        ],
    };
    (line, bars)
}

#[test]
fn the_report_page_renders_in_headless_chromium() {
    let Some(bin) = chromium() else { return };
    let dir = tempfile::tempdir().expect("tempdir");
    let (line, bars) = charts();
    // The SVG page puts the chart first so that it lies inside the 900-pixel window; the PNG
    // gets a page of its own, for the same reason.
    let table = Block::Table {
        caption: "Table I: noise × domain".into(),
        header: vec!["noise".into(), "K".into(), "HM".into()],
        rows: vec![
            vec!["10%".into(), "52.1 ± 0.4".into(), "31.7".into()],
            vec!["<b>&amp</b>".into(), "n/a".into()],
        ],
        notes: vec!["mean ± std over 3 seeds".into()],
    };
    let svg_page = Page {
        title: "sweep demo".into(),
        subtitle: "synthetic data".into(),
        sections: vec![
            Section {
                heading: "Fig. 1".into(),
                blocks: vec![Block::Svg { caption: "inline".into(), svg: plot::line_svg(&line) }],
            },
            Section { heading: "Tables".into(), blocks: vec![table] },
        ],
    };
    let png_page = Page {
        title: "sweep demo".into(),
        subtitle: String::new(),
        sections: vec![Section {
            heading: "Classes".into(),
            blocks: vec![Block::Png { caption: "embedded".into(), png: plot::bar_png(&bars) }],
        }],
    };
    let svg_file = dir.path().join("svg.html");
    let png_file = dir.path().join("png.html");
    for (page, file) in [(&svg_page, &svg_file), (&png_page, &png_file)] {
        let html = render(page);
        assert!(!html.contains("http://") && !html.contains("https://"), "offline page");
        std::fs::write(file, html).expect("write the page");
    }
    let colours = [plot::series_colour(0), plot::series_colour(1)];

    // The inline SVG is drawn: both series' colours show on screen.
    let counts = screenshot_counts(&bin, dir.path(), &svg_file, &colours);
    eprintln!("report_page: SVG series pixels on screen {counts:?}");
    assert!(counts.iter().all(|&n| n > 200), "SVG series colours on screen: {counts:?}");
    // And the embedded PNG (data: URI) is decoded and drawn.
    let counts = screenshot_counts(&bin, dir.path(), &png_file, &colours);
    eprintln!("report_page: PNG bar pixels on screen {counts:?}");
    assert!(counts.iter().all(|&n| n > 2000), "PNG bar colours on screen: {counts:?}");

    // The DOM holds the table's cells, with the markup-like cell kept as text.
    let dom = browse(&bin, dir.path(), &svg_file, "--dump-dom", "svg-dom");
    for cell in [">10%</td>", ">52.1 ± 0.4</td>", ">31.7</td>", ">n/a</td>", ">noise</th>"] {
        assert!(dom.contains(cell), "DOM lacks {cell}:\n{dom}");
    }
    assert!(dom.contains("&lt;b&gt;&amp;amp&lt;/b&gt;"), "escaped cell:\n{dom}");
    assert!(!dom.contains("<b>"), "a cell's text became markup");
    assert!(dom.contains("Table 1. Table I: noise × domain</caption>"));
    assert!(dom.contains("<svg") && dom.contains("<circle"), "the chart is in the DOM");
    let dom = browse(&bin, dir.path(), &png_file, "--dump-dom", "png-dom");
    assert!(dom.contains("src=\"data:image/png;base64,iVBORw0KGgo"), "the PNG is embedded");
}
