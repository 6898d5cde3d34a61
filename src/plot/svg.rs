//! The SVG writer the plots share: the document (SVG 1.1, viewBox-based, 800 × 600 user units),
//! text escaping, and numbers printed with at most two decimals so files stay small.

use std::fmt::{self, Write};

/// Default canvas width (user units; also the `width` attribute, in px).
pub(crate) const WIDTH: f64 = 800.0;
/// Default canvas height (user units).
pub(crate) const HEIGHT: f64 = 600.0;
/// Sans-serif stack: DejaVu Sans where it exists (Linux renderers), then the usual ones.
const FONT_FAMILY: &str = "DejaVu Sans, Helvetica, Arial, sans-serif";
/// Text colour.
pub(crate) const INK: &str = "#222";

/// A number in user units, printed rounded to two decimals with trailing zeros dropped
/// (`12.5`, `3`, `-0.25`; never `-0`); non-finite values print as `0`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        if !v.is_finite() {
            return f.write_str("0");
        }
        let hundredths = (v * 100.0).round();
        if hundredths.abs() >= 9.0e15 {
            return write!(f, "{}", v.round());
        }
        // In range: |hundredths| < 9e15 < i64::MAX, so the cast is exact.
        let h = hundredths as i64;
        let sign = if h < 0 { "-" } else { "" };
        let (int, frac) = (h.unsigned_abs() / 100, h.unsigned_abs() % 100);
        match frac {
            0 => write!(f, "{sign}{int}"),
            _ if frac % 10 == 0 => write!(f, "{sign}{int}.{}", frac / 10),
            _ => write!(f, "{sign}{int}.{frac:02}"),
        }
    }
}

/// `s` made safe for XML character data and attribute values: `& < > " '` become entities and
/// characters XML 1.0 forbids (C0 controls other than tab, newline, carriage return) are dropped.
pub(crate) fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(' '),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => {}
            c => out.push(c),
        }
    }
    out
}

/// `s` cut to at most `max_chars` characters, with `…` marking a cut.
pub(crate) fn truncate(s: &str, max_chars: usize) -> String {
    if s.chars().count() <= max_chars {
        return s.to_owned();
    }
    let mut out: String = s.chars().take(max_chars.saturating_sub(1)).collect();
    out.push('…');
    out
}

/// Rough width of `s` in user units at font size `size` (DejaVu Sans averages ~0.6 em).
pub(crate) fn text_width(s: &str, size: f64) -> f64 {
    s.chars().count() as f64 * size * 0.6
}

/// Horizontal text anchor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Anchor {
    Start,
    Middle,
    End,
}

impl Anchor {
    fn as_str(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
}

/// One text item: position, size, anchor, rotation (degrees, about the anchor point) and
/// extra presentation attributes (trusted constants such as `font-weight="600"`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Text<'a> {
    pub at: [f64; 2],
    pub size: f64,
    pub anchor: Anchor,
    pub rotate: f64,
    pub attrs: &'a str,
}

impl<'a> Text<'a> {
    pub(crate) fn new(at: [f64; 2], size: f64, anchor: Anchor) -> Self {
        Self {
            at,
            size,
            anchor,
            rotate: 0.0,
            attrs: "",
        }
    }

    pub(crate) fn rotated(self, degrees: f64) -> Self {
        Self {
            rotate: degrees,
            ..self
        }
    }

    pub(crate) fn attrs(self, attrs: &'a str) -> Self {
        Self { attrs, ..self }
    }
}

/// Path data (`d`) built from absolute move/line commands.
#[derive(Debug, Default)]
pub(crate) struct PathData {
    d: String,
    in_line: bool,
}

impl PathData {
    pub(crate) fn move_to(&mut self, p: [f64; 2]) {
        let _ = write!(self.d, "M{} {}", Num(p[0]), Num(p[1]));
        self.in_line = false;
    }

    pub(crate) fn line_to(&mut self, p: [f64; 2]) {
        let cmd = if self.in_line { " " } else { "L" };
        let _ = write!(self.d, "{cmd}{} {}", Num(p[0]), Num(p[1]));
        self.in_line = true;
    }

    /// A zero-length subpath at `p`: a dot where the stroke has round caps (SVG 1.1 §11.4).
    pub(crate) fn dot(&mut self, p: [f64; 2]) {
        self.move_to(p);
        self.d.push_str("h0");
    }

    pub(crate) fn close(&mut self) {
        self.d.push('Z');
        self.in_line = false;
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.d.is_empty()
    }

    pub(crate) fn as_str(&self) -> &str {
        &self.d
    }
}

/// An SVG document being written. Attribute fragments passed as `attrs` are trusted constants
/// written by this module; every caller-supplied string goes through [`escape`].
#[derive(Debug)]
pub(crate) struct Svg {
    out: String,
}

impl Svg {
    /// The root element (with `xmlns`, `version="1.1"`, a viewBox and the default size), a
    /// `<title>`, and a white background.
    pub(crate) fn new(title: &str) -> Self {
        let mut out = String::with_capacity(16 * 1024);
        let _ = write!(
            out,
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
             <svg xmlns=\"http://www.w3.org/2000/svg\" version=\"1.1\" \
             width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
             font-family=\"{FONT_FAMILY}\" fill=\"{INK}\">\n\
             <title>{t}</title>\n\
             <rect width=\"{w}\" height=\"{h}\" fill=\"#fff\"/>\n",
            w = Num(WIDTH),
            h = Num(HEIGHT),
            t = escape(title),
        );
        Self { out }
    }

    /// Raw markup; `markup` must be well-formed and contain no caller text.
    pub(crate) fn raw(&mut self, markup: &str) {
        self.out.push_str(markup);
    }

    pub(crate) fn line(&mut self, a: [f64; 2], b: [f64; 2], attrs: &str) {
        let _ = writeln!(
            self.out,
            "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" {attrs}/>",
            Num(a[0]),
            Num(a[1]),
            Num(b[0]),
            Num(b[1]),
        );
    }

    pub(crate) fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, attrs: &str) {
        let _ = writeln!(
            self.out,
            "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" {attrs}/>",
            Num(x),
            Num(y),
            Num(w.max(0.0)),
            Num(h.max(0.0)),
        );
    }

    pub(crate) fn circle(&mut self, c: [f64; 2], r: f64, attrs: &str) {
        let _ = writeln!(
            self.out,
            "<circle cx=\"{}\" cy=\"{}\" r=\"{}\" {attrs}/>",
            Num(c[0]),
            Num(c[1]),
            Num(r)
        );
    }

    pub(crate) fn path(&mut self, d: &PathData, attrs: &str) {
        if !d.is_empty() {
            let _ = writeln!(self.out, "<path d=\"{}\" {attrs}/>", d.as_str());
        }
    }

    /// `content` (caller text, escaped here) at `t`; `dy="0.35em"` centres it vertically on
    /// `t.at` when `center_v`.
    pub(crate) fn text(&mut self, t: Text<'_>, center_v: bool, content: &str) {
        let _ = write!(
            self.out,
            "<text x=\"{}\" y=\"{}\" font-size=\"{}\" text-anchor=\"{}\"",
            Num(t.at[0]),
            Num(t.at[1]),
            Num(t.size),
            t.anchor.as_str(),
        );
        if center_v {
            self.out.push_str(" dy=\"0.35em\"");
        }
        if t.rotate != 0.0 {
            let _ = write!(
                self.out,
                " transform=\"rotate({} {} {})\"",
                Num(t.rotate),
                Num(t.at[0]),
                Num(t.at[1])
            );
        }
        if !t.attrs.is_empty() {
            self.out.push(' ');
            self.out.push_str(t.attrs);
        }
        let _ = writeln!(self.out, ">{}</text>", escape(content));
    }

    pub(crate) fn finish(mut self) -> String {
        self.out.push_str("</svg>\n");
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_have_at_most_two_decimals_and_no_negative_zero() {
        let cases = [
            (0.0, "0"),
            (-0.0, "0"),
            (-0.001, "0"),
            (1.0, "1"),
            (1.5, "1.5"),
            (1.25, "1.25"),
            (1.255_1, "1.26"),
            (-1.23456, "-1.23"),
            (799.999, "800"),
            (0.05, "0.05"),
            (f64::NAN, "0"),
            (f64::INFINITY, "0"),
        ];
        for (v, want) in cases {
            assert_eq!(Num(v).to_string(), want, "{v}");
        }
    }

    #[test]
    fn escape_replaces_markup_and_drops_controls() {
        assert_eq!(
            escape("a<b>&\"c\"'d'"),
            "a&lt;b&gt;&amp;&quot;c&quot;&apos;d&apos;"
        );
        assert_eq!(escape("x\u{1}y\nz"), "xy z");
        assert_eq!(escape("Σ_xy [m²]"), "Σ_xy [m²]");
    }

    #[test]
    fn truncate_marks_the_cut() {
        assert_eq!(truncate("abcdef", 10), "abcdef");
        assert_eq!(truncate("abcdef", 4), "abc…");
    }

    #[test]
    fn document_has_one_root_with_xmlns() {
        let mut svg = Svg::new("t");
        svg.text(Text::new([1.0, 2.0], 12.0, Anchor::Middle), true, "<&>");
        let s = svg.finish();
        assert!(s.contains("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert!(s.contains("&lt;&amp;&gt;"));
        assert_eq!(s.matches("<svg").count(), 1);
        assert!(s.trim_end().ends_with("</svg>"));
    }
}
