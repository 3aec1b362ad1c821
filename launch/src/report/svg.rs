//! Just enough SVG for the thesis's figures: line plots against time and paths
//! over the map. Plain text, no dependency, deterministic output.

use std::fmt::Write;

const W: f64 = 720.0;
const H: f64 = 360.0;
const MARGIN: [f64; 4] = [60.0, 20.0, 30.0, 50.0]; // left, right, top, bottom
const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

/// One named polyline.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// A filled or stroked shape of the map, in world coordinates.
pub enum Shape {
    Circle { center: [f64; 2], radius: f64 },
    Polygon(Vec<[f64; 2]>),
}

fn bounds(series: &[Series], extra: &[(f64, f64)]) -> Option<[f64; 4]> {
    let mut b = [
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    ];
    for &(x, y) in series.iter().flat_map(|s| s.points.iter()).chain(extra) {
        if x.is_finite() && y.is_finite() {
            b = [b[0].min(x), b[1].max(x), b[2].min(y), b[3].max(y)];
        }
    }
    if !b[0].is_finite() {
        return None;
    }
    if b[1] - b[0] < 1e-9 {
        b[1] = b[0] + 1.0;
    }
    if b[3] - b[2] < 1e-9 {
        b[3] = b[2] + 1.0;
    }
    Some(b)
}

/// About five round tick values covering [lo, hi].
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0, 20.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| (hi - lo) / s <= 7.0)
        .unwrap_or(20.0 * mag);
    let first = (lo / step).ceil() as i64;
    let mut out = Vec::new();
    for k in first..first + 20 {
        let t = k as f64 * step;
        if t > hi + step * 1e-9 {
            break;
        }
        out.push(t);
    }
    out
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A line plot of `series` against x, with horizontal reference lines.
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    hlines: &[(f64, &str)],
) -> String {
    let mut svg = header(title);
    let Some(mut b) = bounds(series, &[]) else {
        let _ = writeln!(
            svg,
            "<text x='{}' y='{}' text-anchor='middle'>no data</text></svg>",
            W / 2.0,
            H / 2.0
        );
        return svg;
    };
    for (y, _) in hlines {
        if y.is_finite() {
            b[2] = b[2].min(*y);
            b[3] = b[3].max(*y);
        }
    }
    let pad = (b[3] - b[2]) * 0.05;
    b[2] -= pad;
    b[3] += pad;
    let sx = |x: f64| MARGIN[0] + (x - b[0]) / (b[1] - b[0]) * (W - MARGIN[0] - MARGIN[1]);
    let sy = |y: f64| H - MARGIN[3] - (y - b[2]) / (b[3] - b[2]) * (H - MARGIN[2] - MARGIN[3]);
    axes(&mut svg, &b, &sx, &sy, x_label, y_label);
    for (y, label) in hlines {
        let _ = writeln!(
            svg,
            "<line x1='{:.1}' y1='{:.1}' x2='{:.1}' y2='{:.1}' stroke='#888' stroke-dasharray='4 3'/>\
             <text x='{:.1}' y='{:.1}' font-size='10' fill='#555' text-anchor='end'>{}</text>",
            sx(b[0]),
            sy(*y),
            sx(b[1]),
            sy(*y),
            sx(b[1]) - 2.0,
            sy(*y) - 3.0,
            escape(label)
        );
    }
    for (k, s) in series.iter().enumerate() {
        polyline(
            &mut svg,
            s.points.iter().map(|&(x, y)| (sx(x), sy(y))),
            COLORS[k % COLORS.len()],
            1.2,
        );
        legend(&mut svg, k, &s.name);
    }
    svg.push_str("</svg>\n");
    svg
}

/// Paths over the map, equal scale on both axes.
pub fn map_plot(title: &str, shapes: &[Shape], paths: &[Series]) -> String {
    let mut extra = Vec::new();
    for shape in shapes {
        match shape {
            Shape::Circle { center, radius } => {
                extra.push((center[0] - radius, center[1] - radius));
                extra.push((center[0] + radius, center[1] + radius));
            }
            Shape::Polygon(points) => extra.extend(points.iter().map(|p| (p[0], p[1]))),
        }
    }
    let mut svg = header(title);
    let Some(mut b) = bounds(paths, &extra) else {
        svg.push_str("</svg>\n");
        return svg;
    };
    // Equal aspect: widen the narrower axis.
    let (pw, ph) = (W - MARGIN[0] - MARGIN[1], H - MARGIN[2] - MARGIN[3]);
    let scale = ((b[1] - b[0]) / pw).max((b[3] - b[2]) / ph) * 1.05;
    let (cx, cy) = ((b[0] + b[1]) / 2.0, (b[2] + b[3]) / 2.0);
    b = [
        cx - scale * pw / 2.0,
        cx + scale * pw / 2.0,
        cy - scale * ph / 2.0,
        cy + scale * ph / 2.0,
    ];
    let sx = |x: f64| MARGIN[0] + (x - b[0]) / scale;
    let sy = |y: f64| H - MARGIN[3] - (y - b[2]) / scale;
    axes(&mut svg, &b, &sx, &sy, "x (m)", "y (m)");
    for shape in shapes {
        match shape {
            Shape::Circle { center, radius } => {
                let _ = writeln!(
                    svg,
                    "<circle cx='{:.1}' cy='{:.1}' r='{:.1}' fill='#bbb' stroke='#555'/>",
                    sx(center[0]),
                    sy(center[1]),
                    radius / scale
                );
            }
            Shape::Polygon(points) => {
                let pts: Vec<String> = points
                    .iter()
                    .map(|p| format!("{:.1},{:.1}", sx(p[0]), sy(p[1])))
                    .collect();
                let _ = writeln!(
                    svg,
                    "<polygon points='{}' fill='#bbb' stroke='#555'/>",
                    pts.join(" ")
                );
            }
        }
    }
    for (k, s) in paths.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        polyline(
            &mut svg,
            s.points.iter().map(|&(x, y)| (sx(x), sy(y))),
            color,
            1.5,
        );
        if let Some(&(x, y)) = s.points.first() {
            let _ = writeln!(
                svg,
                "<circle cx='{:.1}' cy='{:.1}' r='3' fill='{color}'/>",
                sx(x),
                sy(y)
            );
        }
        legend(&mut svg, k, &s.name);
    }
    svg.push_str("</svg>\n");
    svg
}

fn header(title: &str) -> String {
    format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{W}' height='{H}' viewBox='0 0 {W} {H}' \
         font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n\
         <text x='{}' y='18' text-anchor='middle' font-size='14'>{}</text>\n",
        W / 2.0,
        escape(title)
    )
}

fn axes(
    svg: &mut String,
    b: &[f64; 4],
    sx: &dyn Fn(f64) -> f64,
    sy: &dyn Fn(f64) -> f64,
    x_label: &str,
    y_label: &str,
) {
    let (x0, x1, y0, y1) = (sx(b[0]), sx(b[1]), sy(b[2]), sy(b[3]));
    let _ = writeln!(
        svg,
        "<rect x='{x0:.1}' y='{y1:.1}' width='{:.1}' height='{:.1}' fill='none' stroke='#333'/>",
        x1 - x0,
        y0 - y1
    );
    for t in ticks(b[0], b[1]) {
        let _ = writeln!(
            svg,
            "<line x1='{0:.1}' y1='{1:.1}' x2='{0:.1}' y2='{2:.1}' stroke='#eee'/><text x='{0:.1}' y='{3:.1}' text-anchor='middle' font-size='10'>{4}</text>",
            sx(t),
            y0,
            y1,
            y0 + 14.0,
            fmt_tick(t)
        );
    }
    for t in ticks(b[2], b[3]) {
        let _ = writeln!(
            svg,
            "<line x1='{1:.1}' y1='{0:.1}' x2='{2:.1}' y2='{0:.1}' stroke='#eee'/><text x='{3:.1}' y='{4:.1}' text-anchor='end' font-size='10'>{5}</text>",
            sy(t),
            x0,
            x1,
            x0 - 4.0,
            sy(t) + 3.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        svg,
        "<text x='{:.1}' y='{:.1}' text-anchor='middle'>{}</text>",
        (x0 + x1) / 2.0,
        H - 12.0,
        escape(x_label)
    );
    let _ = writeln!(
        svg,
        "<text transform='translate(14 {:.1}) rotate(-90)' text-anchor='middle'>{}</text>",
        (y0 + y1) / 2.0,
        escape(y_label)
    );
}

fn fmt_tick(t: f64) -> String {
    let s = format!("{t:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_owned()
    } else {
        s.to_owned()
    }
}

fn polyline(svg: &mut String, points: impl Iterator<Item = (f64, f64)>, color: &str, width: f64) {
    let mut text = String::new();
    for (x, y) in points {
        if x.is_finite() && y.is_finite() {
            let _ = write!(text, "{x:.1},{y:.1} ");
        }
    }
    let _ = writeln!(
        svg,
        "<polyline points='{}' fill='none' stroke='{color}' stroke-width='{width}'/>",
        text.trim_end()
    );
}

fn legend(svg: &mut String, k: usize, name: &str) {
    let y = MARGIN[2] + 14.0 + 14.0 * k as f64;
    let x = W - MARGIN[1] - 120.0;
    let _ = writeln!(
        svg,
        "<line x1='{x:.1}' y1='{y:.1}' x2='{:.1}' y2='{y:.1}' stroke='{}' stroke-width='2'/><text x='{:.1}' y='{:.1}' font-size='11'>{}</text>",
        x + 18.0,
        COLORS[k % COLORS.len()],
        x + 22.0,
        y + 4.0,
        escape(name)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 10.0), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.37, 0.81);
        assert!(t.first().unwrap() >= &-0.37 && t.last().unwrap() <= &0.81 && t.len() >= 4);
    }

    #[test]
    fn plots_are_well_formed_and_deterministic() {
        let series = [Series {
            name: "f1 <x>".into(),
            points: vec![(0.0, 0.1), (1.0, 0.3), (2.0, f64::NAN)],
        }];
        let a = line_plot("error", "t (s)", "m", &series, &[(0.2, "0.2 m")]);
        assert_eq!(
            a,
            line_plot("error", "t (s)", "m", &series, &[(0.2, "0.2 m")])
        );
        assert!(a.starts_with("<svg") && a.trim_end().ends_with("</svg>"));
        assert!(a.contains("f1 &lt;x&gt;") && !a.contains("NaN"));
        let map = map_plot(
            "paths",
            &[Shape::Circle {
                center: [1.0, 1.0],
                radius: 0.4,
            }],
            &series,
        );
        assert!(map.contains("<circle") && map.contains("<polyline"));
    }
}
