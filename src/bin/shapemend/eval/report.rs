//! Aggregates of an evaluation and its files: Markdown tables, CSV rows, error curves.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::{EvalDataset, EvalError, EvalReport, ObjectRow, PartScore, RowStatus};
use shapemend::data::shapes::ShapeClass;
use shapemend::geometry::metrics::{ARTEFACT_RADIUS, INTERFACE_EPSILON, JoinReport};
use shapemend::geometry::transform::MODEL_DOMAIN_HALF_EXTENT;

/// Name of the Markdown tables in an output directory.
pub const MARKDOWN_FILE: &str = "eval.md";

/// Name of the per-object CSV in an output directory.
pub const CSV_FILE: &str = "eval.csv";

/// Name of the cumulative error curves in an output directory.
pub const CURVES_FILE: &str = "eval-curves.png";

/// Share of C's surface outside the model domain above which an object counts as beyond the
/// model frame's reach (a thousandth: sampling noise at the domain's face stays below).
pub const BEYOND_DOMAIN_THRESHOLD: f64 = 1e-3;

/// Tables print Chamfer distances in units of 1e-4, as the paper does.
pub(super) const CD_SCALE: f64 = 1e4;

/// Mean and median of some values (NaN for none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// How many values.
    pub count: usize,
    /// Their mean.
    pub mean: f64,
    /// Their median (the mean of the middle two for an even count).
    pub median: f64,
}

impl Stats {
    /// Mean and median of `values`, NaN ones ignored.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut values: Vec<f64> = values.into_iter().filter(|v| !v.is_nan()).collect();
        if values.is_empty() {
            return Self {
                count: 0,
                mean: f64::NAN,
                median: f64::NAN,
            };
        }
        values.sort_by(f64::total_cmp);
        let n = values.len();
        let median = if n % 2 == 1 {
            values[n / 2]
        } else {
            0.5 * (values[n / 2 - 1] + values[n / 2])
        };
        Self {
            count: n,
            mean: values.iter().sum::<f64>() / n as f64,
            median,
        }
    }
}

/// One method's results over a set of objects (one class or all, one data set).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aggregate {
    /// Rows of the method that ran (not skipped).
    pub ran: usize,
    /// Rows with a failed part or restore.
    pub failed: usize,
    /// Rows skipped.
    pub skipped: usize,
    /// Chamfer distance of C at the table's sample count.
    pub complete: Stats,
    /// Chamfer distance of R at the table's sample count.
    pub restoration: Stats,
    /// Chamfer distance of C at the dense sample count.
    pub complete_dense: Stats,
    /// Chamfer distance of R at the dense sample count.
    pub restoration_dense: Stats,
    /// Normal consistency of C (dense).
    pub complete_normals: Stats,
    /// Normal consistency of R (dense).
    pub restoration_normals: Stats,
    /// vol(R ∩ F) / vol(R) of the predicted restorations.
    pub overlap: Stats,
    /// Mean distance of the true break interface to the predicted R.
    pub interface_mean: Stats,
    /// 95th percentile of the same distances.
    pub interface_p95: Stats,
    /// Share of F's outer surface with predicted R within the artefact radius.
    pub artefact: Stats,
    /// Restorations that are one watertight piece, of those measured.
    pub one_watertight_piece: (usize, usize),
}

/// The sampling floors over a set of objects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorAggregate {
    /// C at the table's sample count.
    pub complete: Stats,
    /// R at the table's sample count.
    pub restoration: Stats,
    /// C at the dense sample count.
    pub complete_dense: Stats,
    /// R at the dense sample count.
    pub restoration_dense: Stats,
    /// C's normal consistency against its resampling (dense).
    pub complete_normals: Stats,
    /// R's normal consistency against its resampling (dense).
    pub restoration_normals: Stats,
}

/// The paths [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportFiles {
    /// The Markdown tables.
    pub markdown: PathBuf,
    /// The CSV, one row per object and method.
    pub csv: PathBuf,
    /// The cumulative error curves.
    pub curves: PathBuf,
}

impl EvalReport {
    /// Method labels in evaluation order.
    pub fn method_labels(&self) -> Vec<&str> {
        self.methods
            .iter()
            .map(|(label, _)| label.as_str())
            .collect()
    }

    /// Rows of `dataset`, of `class` (all classes for `None`), of `method` (all for `None`).
    pub fn rows_of<'a>(
        &'a self,
        dataset: EvalDataset,
        class: Option<ShapeClass>,
        method: Option<&'a str>,
    ) -> impl Iterator<Item = &'a ObjectRow> + 'a {
        self.rows.iter().filter(move |r| {
            r.dataset == dataset
                && class.is_none_or(|c| r.class == c)
                && method.is_none_or(|m| r.method == m)
        })
    }

    /// `method`'s results on `dataset`, for one class or (`None`) all.
    pub fn aggregate(
        &self,
        dataset: EvalDataset,
        class: Option<ShapeClass>,
        method: &str,
    ) -> Aggregate {
        let rows: Vec<&ObjectRow> = self.rows_of(dataset, class, Some(method)).collect();
        let part = |pick: fn(&ObjectRow) -> Option<PartScore>, value: fn(&PartScore) -> f64| {
            Stats::of(rows.iter().filter_map(|r| pick(r)).map(|s| value(&s)))
        };
        let complete = |r: &ObjectRow| r.complete;
        let restoration = |r: &ObjectRow| r.restoration;
        Aggregate {
            ran: rows
                .iter()
                .filter(|r| !matches!(r.status, RowStatus::Skipped(_)))
                .count(),
            failed: rows
                .iter()
                .filter(|r| matches!(r.status, RowStatus::Failed(_)))
                .count(),
            skipped: rows
                .iter()
                .filter(|r| matches!(r.status, RowStatus::Skipped(_)))
                .count(),
            complete: part(complete, |s| s.chamfer),
            restoration: part(restoration, |s| s.chamfer),
            complete_dense: part(complete, |s| s.chamfer_dense),
            restoration_dense: part(restoration, |s| s.chamfer_dense),
            complete_normals: part(complete, |s| s.normal_consistency),
            restoration_normals: part(restoration, |s| s.normal_consistency),
            overlap: join(&rows, |j| j.overlap),
            interface_mean: join(&rows, |j| j.interface_mean),
            interface_p95: join(&rows, |j| j.interface_p95),
            artefact: join(&rows, |j| j.artefact_score),
            one_watertight_piece: (
                rows.iter()
                    .filter_map(|r| r.join)
                    .filter(|j| j.pieces == 1 && j.watertight)
                    .count(),
                rows.iter().filter(|r| r.join.is_some()).count(),
            ),
        }
    }

    /// The floors of `dataset`'s objects, for one class or (`None`) all; each object counted
    /// once.
    pub fn floors(&self, dataset: EvalDataset, class: Option<ShapeClass>) -> FloorAggregate {
        let first_method = self.methods.first().map(|(label, _)| label.as_str());
        let floors: Vec<_> = self
            .rows_of(dataset, class, first_method)
            .filter_map(|r| r.floors)
            .collect();
        FloorAggregate {
            complete: Stats::of(floors.iter().map(|f| f.complete)),
            restoration: Stats::of(floors.iter().map(|f| f.restoration)),
            complete_dense: Stats::of(floors.iter().map(|f| f.complete_dense)),
            restoration_dense: Stats::of(floors.iter().map(|f| f.restoration_dense)),
            complete_normals: Stats::of(floors.iter().map(|f| f.complete_normals)),
            restoration_normals: Stats::of(floors.iter().map(|f| f.restoration_normals)),
        }
    }

    /// Restoration (or, with `complete`, complete-shape) Chamfer distances at the table's sample
    /// count of `method` on `dataset`, one per object that ran; a failed part is `None`.
    pub fn errors(&self, dataset: EvalDataset, method: &str, complete: bool) -> Vec<Option<f64>> {
        self.rows_of(dataset, None, Some(method))
            .filter(|r| !matches!(r.status, RowStatus::Skipped(_)))
            .map(|r| if complete { r.complete } else { r.restoration }.map(|s| s.chamfer))
            .collect()
    }

    /// The tables as Markdown: per data set, the table's sample count (mean / median ×1e-4 of C
    /// and R per class and method, then all classes) and the dense sample count with normal
    /// consistency, each with the sampling floor beside it; then the methods and the failures.
    pub fn markdown(&self) -> String {
        let config = &self.config;
        let mut out = String::new();
        let _ = writeln!(out, "# Restoration evaluation\n");
        let _ = writeln!(
            out,
            "Chamfer distance (CD) ×1e-4: squared nearest-neighbour distances between surface \
             samples, the mean in each direction, both directions summed, in the shape's frame \
             (complete shape's longest side 1). {} A failed restore or part counts in \"failed\" \
             and is left out of the means and medians of that part; the curves count it as never \
             below any error. The sampling floor is the ground truth against an independent \
             resampling of itself with the same seeds: no method can score below it.\n",
            match &config.meshes {
                Some((_, objects)) => format!(
                    "{} mesh objects ({}), each stood up, normalised and broken by the fracture \
                     tool for each data set.",
                    objects.len(),
                    objects
                        .iter()
                        .map(|o| o.path.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                None => format!(
                    "{} test objects per class and data set (shape seeds {}..{}).",
                    config.objects_per_class,
                    config.test_seeds().start,
                    config.test_seeds().end
                ),
            }
        );
        for &dataset in &config.datasets {
            self.markdown_table(&mut out, dataset, false);
            self.markdown_table(&mut out, dataset, true);
            self.markdown_join_table(&mut out, dataset);
            self.markdown_pairs(&mut out, dataset);
            self.markdown_reach(&mut out, dataset);
        }
        let _ = writeln!(out, "## Methods\n");
        for (label, lines) in &self.methods {
            let _ = writeln!(out, "- **{label}**");
            for line in lines.split('\n') {
                let _ = writeln!(out, "  - {line}");
            }
        }
        let problems: Vec<&ObjectRow> = self
            .rows
            .iter()
            .filter(|r| matches!(r.status, RowStatus::Failed(_)))
            .collect();
        if !problems.is_empty() {
            let _ = writeln!(out, "\n## Failures\n");
            for r in problems {
                let _ = writeln!(
                    out,
                    "- {}, {} #{} (shape seed {}), {}: {}",
                    r.dataset.name(),
                    r.class,
                    r.index,
                    r.shape_seed,
                    r.method,
                    r.status.reason()
                );
            }
        }
        out
    }

    fn markdown_table(&self, out: &mut String, dataset: EvalDataset, dense: bool) {
        let config = &self.config;
        let samples = if dense {
            config.dense_samples
        } else {
            config.table_samples
        };
        let all = self.floors(dataset, None);
        let (floor_c, floor_r) = if dense {
            (all.complete_dense, all.restoration_dense)
        } else {
            (all.complete, all.restoration)
        };
        let _ = writeln!(
            out,
            "## {dataset}: CD ×1e-4 at {samples} points{}\n",
            if dense { ", normal consistency" } else { "" }
        );
        let _ = writeln!(
            out,
            "Sampling floor at {samples} points (mean / median over objects): complete {} / {}, \
             restoration {} / {}.\n",
            scaled(floor_c.mean),
            scaled(floor_c.median),
            scaled(floor_r.mean),
            scaled(floor_r.median),
        );
        let mut header =
            "| class | method | objects | C mean | C median | R mean | R median |".to_string();
        let mut rule = "|---|---|---|---:|---:|---:|---:|".to_string();
        if dense {
            header.push_str(" NC C | NC R |");
            rule.push_str("---:|---:|");
        }
        let _ = writeln!(out, "{header}\n{rule}");
        for class in self.table_classes() {
            let class_name = class.map_or("all".to_string(), |c| c.to_string());
            for (label, _) in &self.methods {
                let a = self.aggregate(dataset, class, label);
                let objects = if a.ran == 0 {
                    let reason = self
                        .rows_of(dataset, class, Some(label))
                        .find_map(|r| match &r.status {
                            RowStatus::Skipped(reason) => Some(reason.as_str()),
                            _ => None,
                        })
                        .unwrap_or("no objects");
                    format!("skipped: {}", reason.replace('|', "/"))
                } else if a.failed > 0 {
                    format!("{} ({} failed)", a.ran, a.failed)
                } else {
                    a.ran.to_string()
                };
                let parts = if dense {
                    [a.complete_dense, a.restoration_dense]
                } else {
                    [a.complete, a.restoration]
                };
                let normals = dense.then_some([a.complete_normals, a.restoration_normals]);
                write_table_row(out, [&class_name, label, &objects], parts, normals);
            }
            let floors = self.floors(dataset, class);
            let parts = if dense {
                [floors.complete_dense, floors.restoration_dense]
            } else {
                [floors.complete, floors.restoration]
            };
            let normals = dense.then_some([floors.complete_normals, floors.restoration_normals]);
            let objects = parts[0].count.to_string();
            write_table_row(
                out,
                [&class_name, "*sampling floor*", &objects],
                parts,
                normals,
            );
        }
        out.push('\n');
    }

    fn markdown_join_table(&self, out: &mut String, dataset: EvalDataset) {
        let _ = writeln!(
            out,
            "## {dataset}: how the restoration joins F\n\n\
             Overlap: vol(R ∩ F) / vol(R) in %. Interface: distance from the true break interface \
             (true R's surface within {INTERFACE_EPSILON} of F) to the predicted R's surface, in % \
             of the longest side, mean and 95th percentile. Artefacts: share of F's outer surface \
             (farther than {ARTEFACT_RADIUS} from the true R, which itself scores 0) with \
             predicted R within {ARTEFACT_RADIUS}, in %. Means (medians in parentheses) over \
             the restorations that were extracted.\n"
        );
        let _ = writeln!(
            out,
            "| class | method | overlap % | interface mean % | interface p95 % | artefacts % | one watertight piece |\n|---|---|---:|---:|---:|---:|---:|"
        );
        let classes = self.table_classes();
        for class in classes {
            let class_name = class.map_or("all".to_string(), |c| c.to_string());
            for (label, _) in &self.methods {
                let a = self.aggregate(dataset, class, label);
                if a.one_watertight_piece.1 == 0 {
                    continue;
                }
                let cell = |s: Stats| format!("{} ({})", percent(s.mean), percent(s.median));
                let _ = writeln!(
                    out,
                    "| {class_name} | {label} | {} | {} | {} | {} | {} of {} |",
                    cell(a.overlap),
                    cell(a.interface_mean),
                    cell(a.interface_p95),
                    cell(a.artefact),
                    a.one_watertight_piece.0,
                    a.one_watertight_piece.1
                );
            }
        }
        out.push('\n');
    }

    /// Which objects the model frame can hold: a true C that reaches past the model domain in
    /// F's frame cannot be completed by any model, so C is also summarised over the others.
    fn markdown_reach(&self, out: &mut String, dataset: EvalDataset) {
        let Some((first, _)) = self.methods.first() else {
            return;
        };
        let _ = writeln!(
            out,
            "## {dataset}: objects the model frame holds\n\nThe model frame is F's box scaled to \
             longest side 1; a true C whose surface reaches past the model domain (half extent \
             {MODEL_DOMAIN_HALF_EXTENT}) there is partly out of every model's reach. Beyond: \
             objects with more than {:.1} % of C's surface outside (mean share of those). C at \
             {} points over the objects inside.\n",
            BEYOND_DOMAIN_THRESHOLD * 100.0,
            self.config.dense_samples
        );
        let mut header = "| class | beyond | share beyond |".to_string();
        let mut rule = "|---|---:|---:|".to_string();
        for (label, _) in &self.methods {
            header.push_str(&format!(" C {label}, inside |"));
            rule.push_str("---:|");
        }
        let _ = writeln!(out, "{header}\n{rule}");
        for class in self.table_classes() {
            let objects: Vec<&ObjectRow> = self.rows_of(dataset, class, Some(first)).collect();
            let beyond: Vec<f64> = objects
                .iter()
                .map(|r| r.complete_beyond_domain)
                .filter(|&share| share > BEYOND_DOMAIN_THRESHOLD)
                .collect();
            let mut line = format!(
                "| {} | {} of {} | {} |",
                class.map_or("all".to_string(), |c| c.to_string()),
                beyond.len(),
                objects.len(),
                percent(Stats::of(beyond.iter().copied()).mean),
            );
            for (label, _) in &self.methods {
                let inside = Stats::of(
                    self.rows_of(dataset, class, Some(label))
                        .filter(|r| r.complete_beyond_domain <= BEYOND_DOMAIN_THRESHOLD)
                        .filter_map(|r| r.complete)
                        .map(|s| s.chamfer_dense),
                );
                line.push_str(&format!(
                    " {} / {} |",
                    scaled(inside.mean),
                    scaled(inside.median)
                ));
            }
            let _ = writeln!(out, "{line}");
        }
        let _ = writeln!(out);
        for (label, _) in &self.methods {
            let rows: Vec<&ObjectRow> = self.rows_of(dataset, None, Some(label)).collect();
            let reached: Vec<&&ObjectRow> = rows.iter().filter(|r| r.frame_edge.reached).collect();
            if reached.is_empty() {
                continue;
            }
            let again = reached
                .iter()
                .filter(|r| r.frame_edge.large_break_model)
                .count();
            let _ = writeln!(
                out,
                "- {label}: the prediction reached the edge of the model's frame on {} of {} \
                 objects ({}); restored again with the large-break model: {again}",
                reached.len(),
                rows.len(),
                reached
                    .iter()
                    .map(|r| format!("{} {}", r.class, r.index))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let _ = writeln!(out);
    }

    /// Per pair of methods that ran on the same objects, on how many objects the later one's
    /// restoration CD is lower than the earlier one's (e.g. w/ TTT against w/o), at the table's
    /// sample count and at the dense one (where a near tie can fall either way at 2000 points).
    fn markdown_pairs(&self, out: &mut String, dataset: EvalDataset) {
        let labels = self.method_labels();
        let (samples, dense_samples) = (self.config.table_samples, self.config.dense_samples);
        let mut lines = Vec::new();
        for (i, first) in labels.iter().enumerate() {
            for second in &labels[i + 1..] {
                let mut better = 0;
                let mut better_dense = 0;
                let mut compared = 0;
                for a in self.rows_of(dataset, None, Some(first)) {
                    let b = self
                        .rows_of(dataset, None, Some(second))
                        .find(|b| b.class == a.class && b.index == a.index);
                    let (Some(ra), Some(rb)) = (a.restoration, b.and_then(|b| b.restoration))
                    else {
                        continue;
                    };
                    compared += 1;
                    better += usize::from(rb.chamfer < ra.chamfer);
                    better_dense += usize::from(rb.chamfer_dense < ra.chamfer_dense);
                }
                if compared > 0 {
                    let share = |n: usize| 100.0 * n as f64 / compared as f64;
                    lines.push(format!(
                        "- {second} has a lower restoration CD than {first} on {better} of \
                         {compared} objects ({:.0} %) at {samples} points, on {better_dense} \
                         ({:.0} %) at {dense_samples}",
                        share(better),
                        share(better_dense)
                    ));
                }
            }
        }
        if !lines.is_empty() {
            let _ = writeln!(
                out,
                "## {dataset}: object by object\n\n{}\n",
                lines.join("\n")
            );
        }
    }

    /// The classes of the tables, then `None` for all of them.
    fn table_classes(&self) -> Vec<Option<ShapeClass>> {
        self.config
            .classes
            .iter()
            .map(|&c| Some(c))
            .chain(std::iter::once(None))
            .collect()
    }

    /// One CSV row per object and method, Chamfer distances ×1e-4, with a header line.
    pub fn csv(&self) -> String {
        let mut out = String::from(
            "dataset,class,object,shape_seed,fracture_seed,removed_fraction,method,status,reason,\
             table_samples,dense_samples,cd_complete_e4,cd_restoration_e4,cd_complete_dense_e4,\
             cd_restoration_dense_e4,nc_complete,nc_restoration,floor_complete_e4,\
             floor_restoration_e4,floor_complete_dense_e4,floor_restoration_dense_e4,floor_nc_complete,\
             floor_nc_restoration,seconds,overlap,interface_mean,interface_p95,artefact_score,\
             pieces,watertight,complete_beyond_domain,reached_frame_edge,large_break_model,\
             volume_complete,volume_restoration,true_volume_complete,true_volume_restoration,\
             ttt_steps,ttt_kept_step\n",
        );
        for r in &self.rows {
            let score = |s: Option<PartScore>, pick: fn(&PartScore) -> f64, scale: f64| {
                s.map_or(String::new(), |s| number(pick(&s) * scale))
            };
            let floor = |pick: fn(&super::Floors) -> f64| {
                r.floors
                    .map_or(String::new(), |f| number(pick(&f) * CD_SCALE))
            };
            let fields = [
                r.dataset.key().to_string(),
                r.class.to_string(),
                r.index.to_string(),
                r.shape_seed.to_string(),
                r.fracture_seed.to_string(),
                number(r.removed_fraction),
                r.method.clone(),
                r.status.name().to_string(),
                r.status.reason().to_string(),
                self.config.table_samples.to_string(),
                self.config.dense_samples.to_string(),
                score(r.complete, |s| s.chamfer, CD_SCALE),
                score(r.restoration, |s| s.chamfer, CD_SCALE),
                score(r.complete, |s| s.chamfer_dense, CD_SCALE),
                score(r.restoration, |s| s.chamfer_dense, CD_SCALE),
                score(r.complete, |s| s.normal_consistency, 1.0),
                score(r.restoration, |s| s.normal_consistency, 1.0),
                floor(|f| f.complete),
                floor(|f| f.restoration),
                floor(|f| f.complete_dense),
                floor(|f| f.restoration_dense),
                r.floors
                    .map_or(String::new(), |f| number(f.complete_normals)),
                r.floors
                    .map_or(String::new(), |f| number(f.restoration_normals)),
                format!("{:.3}", r.seconds),
                r.join.map_or(String::new(), |j| number(j.overlap)),
                r.join.map_or(String::new(), |j| number(j.interface_mean)),
                r.join.map_or(String::new(), |j| number(j.interface_p95)),
                r.join.map_or(String::new(), |j| number(j.artefact_score)),
                r.join.map_or(String::new(), |j| j.pieces.to_string()),
                r.join.map_or(String::new(), |j| j.watertight.to_string()),
                number(r.complete_beyond_domain),
                r.frame_edge.reached.to_string(),
                r.frame_edge.large_break_model.to_string(),
                score(r.complete, |s| s.volume, 1.0),
                score(r.restoration, |s| s.volume, 1.0),
                r.floors
                    .map_or(String::new(), |f| number(f.complete_volume)),
                r.floors
                    .map_or(String::new(), |f| number(f.restoration_volume)),
                r.ttt.map_or(String::new(), |t| t.steps.to_string()),
                r.ttt.map_or(String::new(), |t| t.kept_step.to_string()),
            ];
            let line: Vec<String> = fields.iter().map(|f| csv_field(f)).collect();
            out.push_str(&line.join(","));
            out.push('\n');
        }
        out
    }
}

/// Writes [`MARKDOWN_FILE`], [`CSV_FILE`] and [`CURVES_FILE`] into `dir` (created if needed).
pub fn write_report(report: &EvalReport, dir: &Path) -> Result<ReportFiles, EvalError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| EvalError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let files = ReportFiles {
        markdown: dir.join(MARKDOWN_FILE),
        csv: dir.join(CSV_FILE),
        curves: dir.join(CURVES_FILE),
    };
    std::fs::write(&files.markdown, report.markdown()).map_err(io(&files.markdown))?;
    std::fs::write(&files.csv, report.csv()).map_err(io(&files.csv))?;
    super::write_curves_png(
        report,
        &files.curves,
        super::CURVES_WIDTH,
        super::CURVES_HEIGHT,
    )?;
    Ok(files)
}

/// Stats of one join metric over the rows that have one.
fn join(rows: &[&ObjectRow], pick: fn(&JoinReport) -> f64) -> Stats {
    Stats::of(rows.iter().filter_map(|r| r.join.as_ref()).map(pick))
}

/// A share as a percentage for a table cell ("–" for none).
fn percent(value: f64) -> String {
    if value.is_nan() {
        "–".into()
    } else {
        format!("{:.2}", 100.0 * value)
    }
}

/// A Chamfer distance ×1e-4 for a table cell ("–" for none).
/// One table row: the three label cells, mean and median of C and R (×1e-4), and the mean
/// normal consistency of C and R when given.
fn write_table_row(
    out: &mut String,
    labels: [&str; 3],
    [complete, restoration]: [Stats; 2],
    normals: Option<[Stats; 2]>,
) {
    let [class, method, objects] = labels;
    let _ = write!(
        out,
        "| {class} | {method} | {objects} | {} | {} | {} | {} |",
        scaled(complete.mean),
        scaled(complete.median),
        scaled(restoration.mean),
        scaled(restoration.median)
    );
    if let Some([c, r]) = normals {
        let _ = write!(out, " {} | {} |", plain(c.mean), plain(r.mean));
    }
    out.push('\n');
}

fn scaled(value: f64) -> String {
    if value.is_nan() {
        "–".into()
    } else {
        format!("{:.2}", value * CD_SCALE)
    }
}

/// A unitless table value ("–" for none).
fn plain(value: f64) -> String {
    if value.is_nan() {
        "–".into()
    } else {
        format!("{value:.3}")
    }
}

/// A CSV number: empty for NaN, otherwise enough digits to reproduce the tables.
fn number(value: f64) -> String {
    if value.is_nan() {
        String::new()
    } else {
        format!("{value:.6}")
    }
}

/// Quotes a CSV field when it holds a comma, a quote or a line break.
fn csv_field(field: &str) -> String {
    if field.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_string()
    }
}
