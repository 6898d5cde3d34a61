//! Colours: viridis (a perceptually uniform map, for values) and a categorical palette (for
//! series and groups).

use std::fmt;

/// An sRGB colour, printed as `#rrggbb`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rgb(pub [u8; 3]);

impl fmt::Display for Rgb {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [r, g, b] = self.0;
        write!(f, "#{r:02x}{g:02x}{b:02x}")
    }
}

/// Viridis (matplotlib's default map, van der Walt & Smith 2015) sampled at t = 0, 1/8, …, 1:
/// `#440154` (dark purple) to `#fde725` (yellow).
pub(crate) const VIRIDIS: [Rgb; 9] = [
    Rgb([0x44, 0x01, 0x54]),
    Rgb([0x47, 0x2d, 0x7b]),
    Rgb([0x3b, 0x52, 0x8b]),
    Rgb([0x2c, 0x72, 0x8e]),
    Rgb([0x21, 0x91, 0x8c]),
    Rgb([0x28, 0xae, 0x80]),
    Rgb([0x5e, 0xc9, 0x62]),
    Rgb([0xad, 0xdc, 0x30]),
    Rgb([0xfd, 0xe7, 0x25]),
];

/// Viridis at `t` ∈ [0, 1] (clamped; NaN gives the low end): linear interpolation between the
/// [`VIRIDIS`] anchors.
pub(crate) fn viridis(t: f64) -> Rgb {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i].0, VIRIDIS[i + 1].0);
    let mix = |k: usize| (f64::from(a[k]) + f * (f64::from(b[k]) - f64::from(a[k]))).round() as u8;
    Rgb([mix(0), mix(1), mix(2)])
}

/// Ten distinct series colours (Tableau 10, matplotlib's default cycle); index wraps.
pub(crate) fn series(i: usize) -> Rgb {
    const PALETTE: [Rgb; 10] = [
        Rgb([0x1f, 0x77, 0xb4]),
        Rgb([0xff, 0x7f, 0x0e]),
        Rgb([0x2c, 0xa0, 0x2c]),
        Rgb([0xd6, 0x27, 0x28]),
        Rgb([0x94, 0x67, 0xbd]),
        Rgb([0x8c, 0x56, 0x4b]),
        Rgb([0xe3, 0x77, 0xc2]),
        Rgb([0x7f, 0x7f, 0x7f]),
        Rgb([0xbc, 0xbd, 0x22]),
        Rgb([0x17, 0xbe, 0xcf]),
    ];
    PALETTE[i % PALETTE.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_endpoints_are_the_documented_colours() {
        assert_eq!(viridis(0.0).to_string(), "#440154");
        assert_eq!(viridis(1.0).to_string(), "#fde725");
        assert_eq!(viridis(0.5).to_string(), "#21918c");
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(7.0), viridis(1.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
    }

    #[test]
    fn viridis_interpolates_and_brightens_monotonically() {
        // Halfway between the first two anchors.
        assert_eq!(viridis(1.0 / 16.0), Rgb([0x46, 0x17, 0x68]));
        // Luma rises along the map (its defining property for reading values).
        let luma = |c: Rgb| {
            let [r, g, b] = c.0.map(f64::from);
            0.299 * r + 0.587 * g + 0.114 * b
        };
        let mut last = -1.0;
        for i in 0..=100 {
            let l = luma(viridis(f64::from(i) / 100.0));
            assert!(l >= last - 0.5, "luma fell at {i}");
            last = l;
        }
    }

    #[test]
    fn series_colours_are_distinct_and_wrap() {
        let first: Vec<Rgb> = (0..10).map(series).collect();
        for (i, a) in first.iter().enumerate() {
            assert!(first[i + 1..].iter().all(|b| a != b));
        }
        assert_eq!(series(10), series(0));
    }
}
