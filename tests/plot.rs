//! The SVG plots through the public API: well-formed standalone documents (a small XML checker
//! below), escaping, non-finite values skipped and counted, equal aspect, bounded size, empty
//! and degenerate input. `writes_examples` leaves one of each plot in /tmp/plots.

use std::collections::HashSet;
use std::f64::consts::PI;

use scancov::plot::{
    BarPlot, HistogramPlot, TrajectoryPlot, bin, grouped_bars, histogram, scales, trajectory,
};

/// Checks that `doc` is well-formed XML with a single `<svg>` root carrying the SVG namespace:
/// an optional `<?xml …?>` prolog, balanced and properly nested tags, quoted attributes with
/// unique names, no raw `<` or stray `&` in text or attributes, nothing after the root.
fn check_svg(doc: &str) -> Result<(), String> {
    let mut rest = doc.trim_start();
    if let Some(after) = rest.strip_prefix("<?xml") {
        let end = after.find("?>").ok_or("unterminated prolog")?;
        rest = after[end + 2..].trim_start();
    }
    let mut stack: Vec<String> = Vec::new();
    let mut roots = 0;
    let mut closed_root = false;
    while !rest.is_empty() {
        let Some(lt) = rest.find('<') else {
            check_text(rest)?;
            if stack.is_empty() && !rest.trim().is_empty() {
                return Err(format!("text outside the root: {rest:?}"));
            }
            break;
        };
        let text = &rest[..lt];
        check_text(text)?;
        if stack.is_empty() && !text.trim().is_empty() {
            return Err(format!("text outside the root: {text:?}"));
        }
        rest = &rest[lt + 1..];
        let gt = tag_end(rest).ok_or("unterminated tag")?;
        let tag = &rest[..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().ok_or_else(|| format!("stray </{name}>"))?;
            if open != name.trim() {
                return Err(format!("<{open}> closed by </{name}>"));
            }
            closed_root |= stack.is_empty();
            continue;
        }
        if closed_root {
            return Err("element after the root".into());
        }
        let self_closing = tag.ends_with('/');
        let body = tag.strip_suffix('/').unwrap_or(tag);
        let (name, attrs) = parse_tag(body)?;
        if stack.is_empty() {
            roots += 1;
            if name != "svg" {
                return Err(format!("root is <{name}>"));
            }
            if !attrs
                .iter()
                .any(|(k, v)| k == "xmlns" && v == "http://www.w3.org/2000/svg")
            {
                return Err("root <svg> lacks the SVG xmlns".into());
            }
        }
        if !self_closing {
            stack.push(name);
        } else {
            closed_root |= stack.is_empty();
        }
    }
    if !stack.is_empty() {
        return Err(format!("unclosed: {stack:?}"));
    }
    if roots != 1 {
        return Err(format!("{roots} root elements"));
    }
    Ok(())
}

/// The index of the `>` ending a tag, skipping quoted attribute values.
fn tag_end(s: &str) -> Option<usize> {
    let mut quote = None;
    for (i, c) in s.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '>') => return Some(i),
            _ => {}
        }
    }
    None
}

/// A tag's name and attributes; errors on unquoted values or repeated names.
fn parse_tag(body: &str) -> Result<(String, Vec<(String, String)>), String> {
    let body = body.trim();
    let name_end = body.find(char::is_whitespace).unwrap_or(body.len());
    let name = &body[..name_end];
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_:".contains(c))
    {
        return Err(format!("bad tag name {name:?}"));
    }
    let mut attrs = Vec::new();
    let mut seen = HashSet::new();
    let mut rest = body[name_end..].trim_start();
    while !rest.is_empty() {
        let eq = rest
            .find('=')
            .ok_or_else(|| format!("attribute without value in <{name}>"))?;
        let key = rest[..eq].trim();
        let after = rest[eq + 1..].trim_start();
        let q = after.chars().next().filter(|c| *c == '"' || *c == '\'');
        let q = q.ok_or_else(|| format!("unquoted {key} in <{name}>"))?;
        let close = after[1..].find(q).ok_or("unterminated attribute")?;
        let value = &after[1..1 + close];
        if value.contains('<') {
            return Err(format!("'<' in attribute {key} of <{name}>"));
        }
        check_text(value)?;
        if !seen.insert(key.to_owned()) {
            return Err(format!("repeated attribute {key} in <{name}>"));
        }
        attrs.push((key.to_owned(), value.to_owned()));
        rest = after[close + 2..].trim_start();
    }
    Ok((name.to_owned(), attrs))
}

/// Character data: every `&` starts an entity (`&name;` or `&#…;`), and no `>` is needed raw.
fn check_text(text: &str) -> Result<(), String> {
    let mut parts = text.split('&');
    parts.next();
    for p in parts {
        let semi = p
            .find(';')
            .ok_or_else(|| format!("stray '&' before {p:?}"))?;
        let entity = &p[..semi];
        let ok = ["amp", "lt", "gt", "quot", "apos"].contains(&entity)
            || entity.strip_prefix('#').is_some_and(|n| !n.is_empty());
        if !ok {
            return Err(format!("unknown entity &{entity};"));
        }
    }
    Ok(())
}

/// Every number inside attribute values has at most two decimals.
fn max_attribute_decimals(doc: &str) -> usize {
    let mut max = 0;
    for (i, part) in doc.split('"').enumerate() {
        // Odd parts are inside quotes; skip the xml prolog's version and text content.
        if i % 2 == 1 {
            for token in part.split(|c: char| !(c.is_ascii_digit() || c == '.')) {
                if let Some((_, frac)) = token.split_once('.') {
                    max = max.max(frac.len());
                }
            }
        }
    }
    max
}

/// A small deterministic generator (64-bit LCG), uniform in [0, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
    }
}

/// A synthetic drive: estimated path, reference path, one value per pose, map points.
struct Drive {
    path: Vec<[f64; 2]>,
    reference: Vec<[f64; 2]>,
    values: Vec<f64>,
    outline: Vec<[f64; 2]>,
}

/// A drive around a rounded 400 m × 250 m block, `n` poses, with tr(Σ_xy) high on the straights
/// and low in the turns (as in the paper's Fig. 3), a drifting estimate, and `m` map points on
/// facades 12 m either side.
fn drive(n: usize, m: usize) -> Drive {
    let (w, h, r) = (400.0, 250.0, 40.0);
    let straight = [w - 2.0 * r, h - 2.0 * r];
    let perimeter = 2.0 * (straight[0] + straight[1]) + 2.0 * PI * r;
    // Position and heading at arc length s along the block.
    // Position, heading, and openness: 0 in a turn, rising to 1 some 60 m into a straight.
    let at = |s: f64| -> ([f64; 2], f64, f64) {
        let mut s = s.rem_euclid(perimeter);
        let corners = [[w - r, r], [w - r, h - r], [r, h - r], [r, r]];
        let starts = [[r, 0.0], [w, r], [w - r, h], [0.0, h - r]];
        for k in 0..4 {
            let len = straight[k % 2];
            let dir = k as f64 * PI / 2.0;
            if s < len {
                let p = [starts[k][0] + s * dir.cos(), starts[k][1] + s * dir.sin()];
                return (p, dir, (s.min(len - s) / 60.0).min(1.0));
            }
            s -= len;
            let arc = PI / 2.0 * r;
            if s < arc {
                let a = dir - PI / 2.0 + s / r;
                let c = corners[k];
                return ([c[0] + r * a.cos(), c[1] + r * a.sin()], dir + s / r, 0.0);
            }
            s -= arc;
        }
        (starts[0], 0.0, 0.0)
    };
    let mut rng = Lcg(7);
    let mut reference = Vec::with_capacity(n);
    let mut path = Vec::with_capacity(n);
    let mut values = Vec::with_capacity(n);
    for i in 0..n {
        let s = perimeter * 1.05 * i as f64 / n as f64;
        let (p, _, open) = at(s);
        reference.push(p);
        let drift = 1.0 + 6.0 * (i as f64 / n as f64);
        path.push([
            p[0] + drift * (s / 90.0).sin(),
            p[1] + drift * (s / 70.0).cos(),
        ]);
        let base = 6e-4 * 50f64.powf(open);
        values.push(base * (0.5 * rng.normal()).exp());
    }
    let mut outline = Vec::with_capacity(m);
    for _ in 0..m {
        let s = perimeter * rng.next();
        let (p, heading, _) = at(s);
        let side = if rng.next() < 0.5 { -12.0 } else { 12.0 } + rng.normal() * 0.3;
        if (s / 35.0).fract() < 0.8 {
            outline.push([p[0] - side * heading.sin(), p[1] + side * heading.cos()]);
        }
    }
    Drive {
        path,
        reference,
        values,
        outline,
    }
}

fn fig3(d: &Drive) -> String {
    trajectory(&TrajectoryPlot {
        title: "Predicted tr(Σ_xy) along the route (sequence 00)",
        path: &d.path,
        values: &d.values,
        value_label: "tr(Σ_xy) [m²]",
        log_colour: true,
        reference: Some(&d.reference),
        outline: &d.outline,
    })
}

#[test]
fn the_checker_rejects_broken_documents() {
    assert!(check_svg("<svg xmlns=\"http://www.w3.org/2000/svg\"><g></g></svg>").is_ok());
    for bad in [
        "<svg><g></g></svg>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\"><g></svg>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\"><text>a < b</text></svg>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\"><text>a & b</text></svg>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\" a=\"1\" a=\"2\"></svg>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\"></svg><svg xmlns=\"http://www.w3.org/2000/svg\"/>",
        "<svg xmlns=\"http://www.w3.org/2000/svg\" x=1></svg>",
    ] {
        assert!(check_svg(bad).is_err(), "accepted {bad}");
    }
}

#[test]
fn every_plot_is_a_well_formed_standalone_svg() {
    let d = drive(2_000, 5_000);
    let a = [1.0, 2.0, 2.5, 3.0];
    let b = [2.0, 2.2, 4.0];
    let categories: Vec<String> = (0..5)
        .map(|i| format!("{}–{}", i * 200, i * 200 + 199))
        .collect();
    let docs = [
        fig3(&d),
        histogram(&HistogramPlot {
            title: "variance",
            x_label: "σ² [m²]",
            series: &[("x", &a), ("y", &b)],
            bins: 5,
            log_x: false,
        }),
        grouped_bars(&BarPlot {
            title: "APE",
            y_label: "APE [m]",
            categories: &categories,
            groups: &[
                ("fixed", &[1.0, 2.0, 3.0, 4.0, 5.0]),
                ("per-frame", &[0.5, 1.5, 2.5, 3.5, 4.5]),
            ],
        }),
    ];
    for doc in &docs {
        check_svg(doc).unwrap();
        assert!(doc.contains("viewBox=\"0 0 800 600\""));
        assert!(doc.contains("sans-serif"));
        assert!(max_attribute_decimals(doc) <= 2, "long numbers");
    }
    // Deterministic.
    assert_eq!(docs[0], fig3(&d));
    // The trajectory has its colour bar (viridis from #440154 to #fde725) and both markers.
    assert!(docs[0].contains("#440154") && docs[0].contains("#fde725"));
    assert!(docs[0].contains("stroke-dasharray"));
    assert!(docs[0].contains("10⁻³"), "log colour bar ticks");
}

#[test]
fn text_is_escaped() {
    let title = "a <b> & \"c\" 'd'";
    let values = [1.0, 2.0];
    let docs = [
        trajectory(&TrajectoryPlot {
            title,
            path: &[[0.0, 0.0], [1.0, 1.0]],
            values: &values,
            value_label: "<&>",
            ..Default::default()
        }),
        histogram(&HistogramPlot {
            title,
            x_label: "<&>",
            series: &[("<&>", &values)],
            ..Default::default()
        }),
        grouped_bars(&BarPlot {
            title,
            y_label: "<&>",
            categories: &["<&>".to_owned()],
            groups: &[("<&>", &[1.0])],
        }),
    ];
    for doc in &docs {
        check_svg(doc).unwrap();
        assert!(doc.contains("a &lt;b&gt; &amp; &quot;c&quot; &apos;d&apos;"));
        assert!(doc.contains("&lt;&amp;&gt;"));
        assert!(!doc.contains("<b>") && !doc.contains("<&>"));
    }
}

#[test]
fn non_finite_values_are_skipped_and_counted() {
    let path = [
        [0.0, 0.0],
        [1.0, 0.0],
        [f64::NAN, 0.0],
        [2.0, 1.0],
        [3.0, 1.0],
    ];
    let values = [1.0, f64::NAN, 2.0, f64::INFINITY, 3.0];
    let doc = trajectory(&TrajectoryPlot {
        title: "t",
        path: &path,
        values: &values,
        ..Default::default()
    });
    check_svg(&doc).unwrap();
    assert!(
        doc.contains("1 path point with non-finite x/y skipped"),
        "{doc}"
    );
    assert!(doc.contains("2 non-finite values skipped"), "{doc}");
    assert!(!doc.contains("NaN") && !doc.contains("inf"));

    let v = [1.0, f64::NAN, 2.0, f64::NEG_INFINITY, 2.0];
    let doc = histogram(&HistogramPlot {
        title: "h",
        series: &[("v", &v)],
        bins: 4,
        ..Default::default()
    });
    check_svg(&doc).unwrap();
    assert!(doc.contains("2 non-finite values skipped"));
    assert!(doc.contains("v (n = 3)"));

    let doc = grouped_bars(&BarPlot {
        title: "b",
        y_label: "APE [m]",
        categories: &["a".to_owned(), "b".to_owned()],
        groups: &[("g", &[f64::NAN, 1.0])],
    });
    check_svg(&doc).unwrap();
    assert!(doc.contains("1 non-finite value skipped"));
}

#[test]
fn the_trajectory_keeps_equal_aspect() {
    let wide = [[0.0, 0.0], [1000.0, 10.0]];
    let tall = [[0.0, 0.0], [3.0, 400.0]];
    let point = [[5.0, 5.0]];
    for path in [&wide[..], &tall[..], &point[..]] {
        let plot = TrajectoryPlot {
            path,
            values: &[1.0, 2.0],
            ..Default::default()
        };
        let (sx, sy) = scales(&plot).unwrap();
        assert!(sx > 0.0 && sy < 0.0, "{sx} {sy}");
        assert!((sx + sy).abs() <= 1e-9 * sx, "unequal aspect: {sx} vs {sy}");
        check_svg(&trajectory(&plot)).unwrap();
    }
    // The wide path fills the width (about 600 user units for 1000 m), not the height.
    let (sx, _) = scales(&TrajectoryPlot {
        path: &wide,
        ..Default::default()
    })
    .unwrap();
    assert!((0.45..0.75).contains(&sx), "{sx}");
    assert_eq!(scales(&TrajectoryPlot::default()), None);
}

#[test]
fn the_trajectory_view_fits_the_path_not_the_map() {
    // A 29 m path in a 250 m map (what a new user saw: a stub in a big frame).
    let path: Vec<[f64; 2]> = (0..30).map(|k| [100.0 + k as f64, 50.0]).collect();
    let reference: Vec<[f64; 2]> = path.iter().map(|p| [p[0], p[1] + 0.5]).collect();
    let map: Vec<[f64; 2]> = (0..2500)
        .map(|k| [(k % 50) as f64 * 5.0, (k / 50) as f64 * 5.0])
        .collect();
    let plot = TrajectoryPlot {
        path: &path,
        reference: Some(&reference),
        outline: &map,
        ..Default::default()
    };
    let (sx, _) = scales(&plot).unwrap();
    // ~600 user units over ~29 m (+ padding): over 15 per metre; the map's 250 m would give 2.4.
    assert!(sx > 15.0, "{sx}");
    let doc = trajectory(&plot);
    check_svg(&doc).unwrap();
    // The reference is drawn after (over) the estimate's coloured path.
    let dashed = doc
        .find("stroke-dasharray=\"6 4\"")
        .expect("a dashed reference");
    let start = doc.find("<circle").expect("the start marker");
    let estimate = doc
        .find("stroke-width=\"2.6\"")
        .expect("the estimate's path");
    assert!(
        estimate < dashed && dashed < start,
        "{estimate} {dashed} {start}"
    );
    // Only a map without a path or reference decides the view itself.
    let (map_only, _) = scales(&TrajectoryPlot {
        outline: &map,
        ..Default::default()
    })
    .unwrap();
    assert!(map_only < 4.0, "{map_only}");
}

#[test]
fn large_inputs_stay_under_a_megabyte() {
    let d = drive(10_000, 100_000);
    let doc = fig3(&d);
    check_svg(&doc).unwrap();
    assert!(doc.len() < 1_000_000, "{} bytes", doc.len());
    // Worst case: a random walk with values jumping bins every point, map points everywhere.
    let mut rng = Lcg(11);
    let walk: Vec<[f64; 2]> = (0..10_000)
        .map(|_| [rng.next() * 500.0, rng.next() * 500.0])
        .collect();
    let noisy: Vec<f64> = (0..10_000).map(|_| rng.next()).collect();
    let cloud: Vec<[f64; 2]> = (0..100_000)
        .map(|_| [rng.next() * 500.0, rng.next() * 500.0])
        .collect();
    let doc = trajectory(&TrajectoryPlot {
        title: "worst case",
        path: &walk,
        values: &noisy,
        reference: Some(&walk),
        outline: &cloud,
        ..Default::default()
    });
    check_svg(&doc).unwrap();
    assert!(doc.len() < 1_000_000, "{} bytes", doc.len());
    let big: Vec<f64> = (0..1_000_000).map(|i| f64::from(i % 977)).collect();
    let doc = histogram(&HistogramPlot {
        title: "h",
        series: &[("v", &big)],
        bins: 10_000,
        ..Default::default()
    });
    assert!(doc.len() < 200_000, "{} bytes", doc.len());
}

#[test]
fn histogram_counts_sum_to_the_finite_values() {
    let mut rng = Lcg(3);
    let a: Vec<f64> = (0..997)
        .map(|i| if i % 50 == 0 { f64::NAN } else { rng.normal() })
        .collect();
    let b: Vec<f64> = (0..313).map(|_| 2.0 + rng.normal()).collect();
    for bins in [0, 1, 7, 40] {
        let binned = bin(&[("a", &a), ("b", &b)], bins, false);
        let finite_a = a.iter().filter(|v| v.is_finite()).count() as u64;
        assert_eq!(binned.counts[0].iter().sum::<u64>(), finite_a);
        assert_eq!(binned.counts[1].iter().sum::<u64>(), 313);
        assert_eq!(binned.non_finite, 20);
        assert_eq!(binned.edges.len(), binned.counts[0].len() + 1);
        assert!(binned.edges.windows(2).all(|w| w[0] < w[1]));
    }
    let positive: Vec<f64> = (0..500)
        .map(|_| 10f64.powf(-6.0 + 5.0 * rng.next()))
        .collect();
    let binned = bin(&[("v", &positive)], 25, true);
    assert_eq!(binned.counts[0].iter().sum::<u64>(), 500);
    let ratios: Vec<f64> = binned.edges.windows(2).map(|w| w[1] / w[0]).collect();
    assert!(
        ratios.iter().all(|r| (r / ratios[0] - 1.0).abs() < 1e-9),
        "log-spaced"
    );
}

#[test]
fn empty_and_degenerate_inputs_do_not_panic() {
    let empty_docs = [
        trajectory(&TrajectoryPlot::default()),
        trajectory(&TrajectoryPlot {
            path: &[[f64::NAN, 1.0]],
            values: &[1.0],
            ..Default::default()
        }),
        histogram(&HistogramPlot::default()),
        histogram(&HistogramPlot {
            series: &[("a", &[]), ("b", &[f64::NAN])],
            ..Default::default()
        }),
        histogram(&HistogramPlot {
            series: &[("a", &[-1.0, 0.0])],
            log_x: true,
            ..Default::default()
        }),
        grouped_bars(&BarPlot::default()),
        grouped_bars(&BarPlot {
            categories: &["a".to_owned()],
            groups: &[],
            ..Default::default()
        }),
        grouped_bars(&BarPlot {
            groups: &[("g", &[f64::NAN])],
            ..Default::default()
        }),
    ];
    for doc in &empty_docs {
        check_svg(doc).unwrap();
        assert!(doc.contains(">no data</text>"), "{doc}");
    }
    let ones = [1.0; 50];
    let drawn = [
        // One point; all-equal values; equal values on a log colour scale.
        trajectory(&TrajectoryPlot {
            path: &[[3.0, 4.0]],
            values: &[0.5],
            ..Default::default()
        }),
        trajectory(&TrajectoryPlot {
            path: &[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            values: &[2.0; 3],
            log_colour: true,
            ..Default::default()
        }),
        // Fewer values than points; only a map.
        trajectory(&TrajectoryPlot {
            path: &[[0.0, 0.0], [1.0, 2.0], [2.0, 2.0]],
            values: &[1.0],
            ..Default::default()
        }),
        trajectory(&TrajectoryPlot {
            outline: &[[0.0, 0.0], [10.0, 5.0]],
            ..Default::default()
        }),
        histogram(&HistogramPlot {
            series: &[("one", &ones)],
            bins: 3,
            log_x: true,
            ..Default::default()
        }),
        histogram(&HistogramPlot {
            series: &[("one", &[0.0])],
            ..Default::default()
        }),
        grouped_bars(&BarPlot {
            groups: &[("g", &[0.0, 0.0])],
            ..Default::default()
        }),
        grouped_bars(&BarPlot {
            groups: &[("g", &[-2.0, 3.0]), ("h", &[1.0])],
            ..Default::default()
        }),
        histogram(&HistogramPlot {
            series: &[("huge", &[-1e308, 1e308])],
            ..Default::default()
        }),
    ];
    for doc in &drawn {
        check_svg(doc).unwrap();
        assert!(!doc.contains("no data"), "{doc}");
        assert!(max_attribute_decimals(doc) <= 2);
    }
}

#[test]
fn sixty_categories_get_readable_rotated_labels() {
    let categories: Vec<String> = (0..60)
        .map(|i| format!("{}–{}", i * 200, i * 200 + 199))
        .collect();
    let fixed: Vec<f64> = (0..60)
        .map(|i| 1.0 + (f64::from(i) * 0.3).sin().abs())
        .collect();
    let predicted: Vec<f64> = fixed.iter().map(|v| v * 0.7).collect();
    let doc = grouped_bars(&BarPlot {
        title: "APE per window",
        y_label: "APE [m]",
        categories: &categories,
        groups: &[("fixed", &fixed), ("per-frame", &predicted)],
    });
    check_svg(&doc).unwrap();
    // Every label is drawn, rotated.
    for c in &categories {
        assert!(doc.contains(&format!(">{c}</text>")), "{c} missing");
    }
    assert!(doc.matches("transform=\"rotate(-90 ").count() >= 60);
}

#[test]
fn writes_examples() {
    let dir = std::path::Path::new("/tmp/plots");
    std::fs::create_dir_all(dir).unwrap();
    let d = drive(10_000, 100_000);
    std::fs::write(dir.join("trajectory.svg"), fig3(&d)).unwrap();

    let mut rng = Lcg(5);
    let mut var = |centre: f64, spread: f64, n: usize| -> Vec<f64> {
        (0..n)
            .map(|_| 10f64.powf(centre + spread * rng.normal()))
            .collect()
    };
    let (x, y, z) = (
        var(-2.0, 0.6, 1500),
        var(-2.4, 0.5, 1500),
        var(-3.5, 0.4, 1500),
    );
    let hist = histogram(&HistogramPlot {
        title: "Localization error variance per axis (KITTI 00)",
        x_label: "variance [m²]",
        series: &[("σ²_x", &x), ("σ²_y", &y), ("σ²_z", &z)],
        bins: 40,
        log_x: true,
    });
    std::fs::write(dir.join("histogram.svg"), hist).unwrap();

    let categories: Vec<String> = (0..24)
        .map(|i| format!("{}–{}", i * 200, i * 200 + 199))
        .collect();
    let fixed: Vec<f64> = (0..24)
        .map(|i| 0.8 + 0.6 * (f64::from(i) * 0.5).sin().abs() + 0.1 * rng.next())
        .collect();
    let predicted: Vec<f64> = fixed
        .iter()
        .map(|v| v * (0.55 + 0.2 * rng.next()))
        .collect();
    let bars = grouped_bars(&BarPlot {
        title: "APE per 200-frame window: fixed vs predicted Σ",
        y_label: "APE (translation RMSE) [m]",
        categories: &categories,
        groups: &[("fixed Σ", &fixed), ("per-frame Σ̂", &predicted)],
    });
    std::fs::write(dir.join("bars.svg"), bars).unwrap();
    for name in ["trajectory.svg", "histogram.svg", "bars.svg"] {
        check_svg(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap();
    }
}
