use super::*;

/// A fresh directory under the system's temp dir, removed on drop.
struct Scratch(PathBuf);
impl Scratch {
    fn new(tag: &str) -> Scratch {
        let p =
            std::env::temp_dir().join(format!("dressflow-figures-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Scratch(p)
    }
}
impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn axes(title: &str) -> Axes {
    Axes {
        title: title.into(),
        x_label: "time (s)".into(),
        y_label: "value (unit)".into(),
    }
}

/// One panel of each kind.
fn every_kind() -> Figure {
    let t: Vec<f64> = (0..50).map(|i| f64::from(i) / 49.0).collect();
    let mut line = Series::line(
        "sine",
        PALETTE[0],
        t.iter().map(|&x| (x, (6.0 * x).sin())).collect(),
    );
    line.band = t
        .iter()
        .map(|&x| (x, (6.0 * x).sin() - 0.2, (6.0 * x).sin() + 0.2))
        .collect();
    let mut raw = Series::line("raw", PALETTE[1], t.iter().map(|&x| (x, x)).collect());
    raw.dashed = true;
    Figure {
        title: "every kind of panel".into(),
        columns: 2,
        panel_size: (520, 380),
        panels: vec![
            Panel::Lines(LineChart {
                axes: axes("lines"),
                series: vec![line, raw],
                limits: vec![Limit {
                    label: "limit".into(),
                    value: 0.5,
                    color: Rgb::RED,
                }],
            }),
            Panel::Bars(BarChart {
                axes: axes("bars"),
                categories: vec!["a".into(), "b".into(), "c".into()],
                series: vec![
                    BarSeries {
                        label: "one".into(),
                        color: PALETTE[0],
                        values: vec![Some(1.0), None, Some(0.5)],
                    },
                    BarSeries {
                        label: "two".into(),
                        color: PALETTE[1],
                        values: vec![Some(0.7), Some(0.2), None],
                    },
                ],
                limits: vec![],
                value_decimals: Some(2),
            }),
            Panel::Latent(LatentMap {
                axes: axes("latent"),
                heat: Heat {
                    label: "variance".into(),
                    x_range: (-1.0, 1.0),
                    y_range: (-2.0, 2.0),
                    values: (0..10)
                        .map(|i| (0..12).map(|j| f64::from(i * j)).collect())
                        .collect(),
                },
                points: t.iter().map(|&x| (x - 0.5, 2.0 * x - 1.0, x)).collect(),
                points_label: "training".into(),
                path: t.iter().map(|&x| (x - 0.5, 1.5 * x - 1.0)).collect(),
                path_label: "mean".into(),
            }),
            Panel::Timeline(Timeline {
                axes: axes("timeline"),
                x_range: (0.0, 10.0),
                rows: vec![
                    TimelineRow {
                        label: "held".into(),
                        spans: vec![(1.0, 2.0), (5.0, 9.0)],
                    },
                    TimelineRow {
                        label: "never".into(),
                        spans: vec![],
                    },
                ],
            }),
        ],
    }
}

#[test]
fn every_kind_of_panel_is_written_as_svg_and_png_of_the_figure_size() {
    let dir = Scratch::new("kinds");
    let fig = every_kind();
    let written = fig.write(&dir.0, "all").unwrap();
    assert_eq!(written.size, (1040, 760 + draw::TITLE_HEIGHT));
    let svg = std::fs::read_to_string(&written.svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("every kind of panel") && svg.contains("never"));
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&written.png).unwrap(),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), written.size);
    // Drawn, not blank: a good share of the pixels is not white.
    let inked = buf.chunks(3).filter(|p| p.iter().any(|&c| c < 200)).count();
    assert!(inked > buf.len() / 3 / 50, "only {inked} inked pixels");
}

#[test]
fn bad_data_names_the_panel_and_an_unwritable_directory_its_path() {
    let dir = Scratch::new("errors");
    let mut fig = every_kind();
    if let Panel::Lines(c) = &mut fig.panels[0] {
        c.series[0].points[3].1 = f64::NAN;
    }
    let e = fig.write(&dir.0, "bad").unwrap_err();
    assert!(
        matches!(&e, FigureError::Data { panel, .. } if panel == "lines"),
        "{e}"
    );
    assert!(e.to_string().contains("`sine` is not finite"), "{e}");

    let missing = dir.0.join("no/such/dir");
    let e = every_kind().write(&missing, "x").unwrap_err();
    assert!(matches!(e, FigureError::Write { .. }), "{e}");
    assert!(e.to_string().contains("no/such/dir/x.svg"), "{e}");
}

#[test]
fn empty_charts_are_refused() {
    let fig = Figure {
        title: "empty".into(),
        columns: 1,
        panel_size: (400, 300),
        panels: vec![Panel::Lines(LineChart {
            axes: axes("nothing"),
            series: vec![Series::line("none", PALETTE[0], vec![])],
            limits: vec![],
        })],
    };
    let e = fig.write(Path::new("/nonexistent"), "x").unwrap_err();
    assert!(e.to_string().contains("no data to draw"), "{e}");
}
