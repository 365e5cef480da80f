//! `plots`: line charts for the figures people would rather look at than read (training loss
//! curves, predicted-vs-measured force rollouts), written as a PNG and an SVG side by side.
//!
//! Main design decision: text is drawn with an embedded font (DejaVu Sans Mono, Bitstream Vera
//! licence, `assets/DejaVu-LICENSE.txt`) through plotters' pure-Rust `ab_glyph` path, so charts
//! render identically on a headless robot computer with no fontconfig or system fonts, and the
//! PNG is encoded with the `png` crate the workspace already uses.
//!
//! ```
//! use plots::{LineChart, Series};
//! let dir = tempfile::tempdir().unwrap();
//! let loss: Vec<(f64, f64)> = (0..50).map(|i| (i as f64, 1.0 / (1.0 + i as f64))).collect();
//! let chart = LineChart::new("Stage 1 loss", "step", "loss").log_y().with(Series::new("train", loss));
//! let [png, svg] = chart.save(dir.path().join("loss")).unwrap();
//! assert!(png.exists() && svg.exists());
//! ```

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// An axis range `(min, max)`.
type Span = (f64, f64);

const FONT: &[u8] = include_bytes!("../assets/DejaVuSansMono.ttf");
const FAMILY: &str = "sans-serif";

/// Why a chart could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The chart has nothing to draw.
    #[error("chart {title:?}: no data points")]
    Empty {
        /// The chart title.
        title: String,
    },
    /// A value cannot be placed on the axes (NaN, infinite, or not positive on a log axis).
    #[error("chart {title:?}, series {series:?}: point {index} ({x}, {y}) {why}")]
    BadPoint {
        /// The chart title.
        title: String,
        /// The series name.
        series: String,
        /// Index of the point in the series.
        index: usize,
        /// x value.
        x: f64,
        /// y value.
        y: f64,
        /// What is wrong with it.
        why: &'static str,
    },
    /// Drawing failed inside plotters.
    #[error("chart {title:?}: drawing failed: {source}")]
    Draw {
        /// The chart title.
        title: String,
        /// The drawing backend's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Writing a file failed.
    #[error("{}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The OS or PNG encoder's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// One named line.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `(x, y)` points in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Dashed instead of solid (e.g. ground truth against predictions).
    pub dashed: bool,
}

impl Series {
    /// A solid line.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), points, dashed: false }
    }

    /// The same line, dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// A chart of several lines over shared axes.
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    /// Caption above the plot.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Logarithmic y axis (loss curves).
    pub log_y: bool,
    /// A y interval the axis always covers (linear axes; e.g. 0..100 for a rate in %).
    pub y_includes: Option<(f64, f64)>,
    /// Size in pixels (PNG) or user units (SVG).
    pub size: (u32, u32),
    /// The lines.
    pub series: Vec<Series>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

impl LineChart {
    /// An empty 900 x 540 chart with a linear y axis.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            log_y: false,
            y_includes: None,
            size: (900, 540),
            series: Vec::new(),
        }
    }

    /// Switches the y axis to a log scale.
    pub fn log_y(mut self) -> Self {
        self.log_y = true;
        self
    }

    /// Makes the (linear) y axis cover `lo..hi` whatever the data.
    pub fn y_includes(mut self, lo: f64, hi: f64) -> Self {
        self.y_includes = Some((lo, hi));
        self
    }

    /// Adds a line.
    pub fn with(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Writes `<stem>.png` and `<stem>.svg` and returns both paths.
    pub fn save(&self, stem: impl AsRef<Path>) -> Result<[PathBuf; 2], PlotError> {
        let stem = stem.as_ref();
        let png_path = stem.with_extension("png");
        let svg_path = stem.with_extension("svg");
        self.write_svg(&svg_path)?;
        self.write_png(&png_path)?;
        Ok([png_path, svg_path])
    }

    /// Writes the chart as an SVG file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        let mut text = String::new();
        {
            let root = SVGBackend::with_string(&mut text, self.size).into_drawing_area();
            self.draw(&root)?;
            root.present().map_err(|e| self.draw_error(e))?;
        }
        std::fs::write(path, text).map_err(|e| PlotError::Write { path: path.to_path_buf(), source: e.into() })
    }

    /// Writes the chart as an RGB PNG file.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        let (w, h) = self.size;
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, self.size).into_drawing_area();
            self.draw(&root)?;
            root.present().map_err(|e| self.draw_error(e))?;
        }
        let werr =
            |source: Box<dyn std::error::Error + Send + Sync>| PlotError::Write { path: path.to_path_buf(), source };
        let file = File::create(path).map_err(|e| werr(e.into()))?;
        let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| werr(e.into()))?;
        writer.write_image_data(&rgb).map_err(|e| werr(e.into()))?;
        writer.finish().map_err(|e| werr(e.into()))
    }

    fn draw_error<E: std::error::Error + Send + Sync + 'static>(&self, e: E) -> PlotError {
        PlotError::Draw { title: self.title.clone(), source: Box::new(e) }
    }

    /// Data bounds after checking every point.
    fn bounds(&self) -> Result<(Span, Span), PlotError> {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for s in &self.series {
            for (index, &(x, y)) in s.points.iter().enumerate() {
                let bad =
                    |why| PlotError::BadPoint { title: self.title.clone(), series: s.name.clone(), index, x, y, why };
                if !x.is_finite() || !y.is_finite() {
                    return Err(bad("is not finite"));
                }
                if self.log_y && y <= 0.0 {
                    return Err(bad("is not positive on a log y axis"));
                }
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
        }
        if x0 > x1 {
            return Err(PlotError::Empty { title: self.title.clone() });
        }
        if x1 - x0 < 1e-12 {
            (x0, x1) = (x0 - 0.5, x1 + 0.5);
        }
        if self.log_y {
            (y0, y1) = (y0 / 1.25, y1 * 1.25);
        } else {
            if let Some((lo, hi)) = self.y_includes {
                (y0, y1) = (y0.min(lo), y1.max(hi));
            }
            if y1 - y0 < 1e-12 {
                // A flat line: a unit band around it, not an axis of identical labels.
                (y0, y1) = (y0 - 0.5, y1 + 0.5);
            }
            let pad = (y1 - y0) * 0.05;
            (y0, y1) = (y0 - pad, y1 + pad);
        }
        Ok(((x0, x1), (y0, y1)))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError>
    where
        DB::ErrorType: 'static,
    {
        register_embedded_font();
        let ((x0, x1), (y0, y1)) = self.bounds()?;
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| self.draw_error(e);
        root.fill(&WHITE).map_err(err)?;
        let mut builder = ChartBuilder::on(root);
        builder.caption(&self.title, (FAMILY, 22)).margin(16).x_label_area_size(44).y_label_area_size(78);
        if self.log_y {
            let mut chart = builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(&self.y_label)
                .label_style((FAMILY, 14))
                .y_label_formatter(&|v| format!("{v:.2e}"))
                .draw()
                .map_err(err)?;
            self.draw_lines(&mut chart).map_err(err)
        } else {
            let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(&self.x_label)
                .y_desc(&self.y_label)
                .label_style((FAMILY, 14))
                .draw()
                .map_err(err)?;
            self.draw_lines(&mut chart).map_err(err)
        }
    }

    fn draw_lines<'a, DB: DrawingBackend + 'a, CT>(
        &self,
        chart: &mut ChartContext<'a, DB, CT>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
    where
        CT: CoordTranslate<From = (f64, f64)>,
    {
        for (i, s) in self.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let style = color.stroke_width(2);
            let anno = if s.dashed {
                chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 5, style))?
            } else {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?
            };
            anno.label(s.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        if self.series.len() > 1 || self.series.iter().any(|s| !s.name.is_empty()) {
            chart
                .configure_series_labels()
                .label_font((FAMILY, 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperRight)
                .draw()?;
        }
        Ok(())
    }
}

fn register_embedded_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse (tested), so failure cannot happen at run
        // time; ignoring the result keeps drawing free of a panic path.
        let _ = register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> LineChart {
        LineChart::new("t", "x", "y")
            .with(Series::new("a", vec![(0.0, 1.0), (1.0, 0.5), (2.0, 0.25)]))
            .with(Series::new("b", vec![(0.0, 0.8), (2.0, 0.1)]).dashed())
    }

    #[test]
    fn embedded_font_parses() {
        assert!(ab_glyph_parse(FONT));
    }

    fn ab_glyph_parse(bytes: &'static [u8]) -> bool {
        register_font("probe", FontStyle::Normal, bytes).is_ok()
    }

    #[test]
    fn writes_png_and_svg_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let [png_path, svg_path] = chart().log_y().save(dir.path().join("c")).unwrap();
        let svg = std::fs::read_to_string(&svg_path).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains(">\na\n</text>") && svg.contains(">\nb\n</text>"),
            "legend text in the SVG"
        );
        let decoder = png::Decoder::new(std::io::BufReader::new(File::open(&png_path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (900, 540));
        // Not a blank canvas: the lines use the palette's first colour somewhere.
        assert!(buf.chunks(3).any(|p| p == [31, 119, 180]));
        // And dark text pixels exist (axis labels drawn with the embedded font).
        assert!(buf.chunks(3).filter(|p| p.iter().all(|&c| c < 60)).count() > 100);
    }

    #[test]
    fn a_flat_line_gets_a_band_and_a_required_interval_is_covered() {
        let flat = LineChart::new("f", "x", "y").with(Series::new("s", vec![(0.0, 0.0), (4.0, 0.0)]));
        let (_, (y0, y1)) = flat.bounds().unwrap();
        assert!(y0 <= -0.5 && y1 >= 0.5, "{y0} {y1}");
        let (_, (y0, y1)) = flat.y_includes(0.0, 100.0).bounds().unwrap();
        assert!(y0 <= 0.0 && (100.0..106.0).contains(&y1), "{y0} {y1}");
    }

    #[test]
    fn bad_points_are_named() {
        let c = LineChart::new("loss", "x", "y").log_y().with(Series::new("train", vec![(0.0, 1.0), (1.0, 0.0)]));
        let e = c.save(std::env::temp_dir().join("never")).unwrap_err().to_string();
        assert!(e.contains("train") && e.contains("point 1") && e.contains("log"), "{e}");
        let c = LineChart::new("f", "x", "y").with(Series::new("s", vec![(f64::NAN, 1.0)]));
        assert!(matches!(c.bounds(), Err(PlotError::BadPoint { index: 0, .. })));
        assert!(matches!(LineChart::new("e", "x", "y").bounds(), Err(PlotError::Empty { .. })));
    }
}
