//! Learning curves as a PNG: team reward and success rate against
//! environment steps, mean over the given runs (seeds) with a min-max band.

use crate::run::MetricsLine;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Reads a run folder's `metrics.jsonl`.
pub fn read_metrics(run: &Path) -> Result<Vec<MetricsLine>, String> {
    let p = if run.is_dir() { run.join("metrics.jsonl") } else { run.to_path_buf() };
    let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| format!("{} line {}: {e}", p.display(), i + 1)))
        .collect()
}

/// Reads a run folder's metrics over all its stages: a run with a refinement stage
/// ([`crate::stages`]) keeps its first stage in `stage-1/`; its lines come first, and
/// the refinement's follow with their iterations, env-steps and times counted on from
/// the first stage's last line. A run of one stage, or a file: [`read_metrics`].
pub fn read_run_metrics(run: &Path) -> Result<Vec<MetricsLine>, String> {
    let first = crate::stages::first_stage_dir(run);
    if !run.is_dir() || !first.join("metrics.jsonl").is_file() {
        return read_metrics(run);
    }
    let mut lines = read_metrics(&first)?;
    let (it, steps, t) = lines.last().map(|l| (l.iteration, l.env_steps, l.time_s)).unwrap_or_default();
    if run.join("metrics.jsonl").is_file() {
        lines.extend(read_metrics(run)?.into_iter().map(|mut l| {
            l.iteration += it;
            l.env_steps += steps;
            l.time_s += t;
            l
        }));
    }
    Ok(lines)
}

/// One curve: mean, min and max over runs at each env-step count present in all runs.
pub struct Curve {
    /// Environment steps.
    pub x: Vec<f64>,
    /// Mean over runs.
    pub mean: Vec<f64>,
    /// Minimum over runs.
    pub lo: Vec<f64>,
    /// Maximum over runs.
    pub hi: Vec<f64>,
}

/// Aggregates `value` of each line over runs, aligned by position (runs of one spec log the same steps).
pub fn curve(runs: &[Vec<MetricsLine>], value: impl Fn(&MetricsLine) -> Option<f64>) -> Curve {
    let per_run: Vec<Vec<(f64, f64)>> =
        runs.iter().map(|r| r.iter().filter_map(|l| value(l).map(|v| (l.env_steps as f64, v))).collect()).collect();
    let len = per_run.iter().map(|r| r.len()).min().unwrap_or(0);
    let mut c = Curve { x: vec![], mean: vec![], lo: vec![], hi: vec![] };
    for k in 0..len {
        let vs: Vec<f64> = per_run.iter().map(|r| r[k].1).collect();
        c.x.push(per_run[0][k].0);
        c.mean.push(vs.iter().sum::<f64>() / vs.len() as f64);
        c.lo.push(vs.iter().cloned().fold(f64::INFINITY, f64::min));
        c.hi.push(vs.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
    }
    c
}

/// Most points a drawn curve keeps; longer ones are averaged in runs of consecutive points.
const MAX_POINTS: usize = 400;

/// `c` with runs of `k` consecutive points averaged (x, mean, min and max each), `k` the
/// least that leaves at most `max_points`; returns `k` too (1: unchanged). The one-world
/// off-policy runs log one episode per line (80,000 lines per 2M env-steps), which drawn
/// raw is a solid block of noise.
pub fn binned(c: Curve, max_points: usize) -> (Curve, usize) {
    let k = c.x.len().div_ceil(max_points.max(1)).max(1);
    if k == 1 {
        return (c, 1);
    }
    let avg = |v: &[f64]| v.chunks(k).map(|b| b.iter().sum::<f64>() / b.len() as f64).collect::<Vec<_>>();
    (Curve { x: avg(&c.x), mean: avg(&c.mean), lo: avg(&c.lo), hi: avg(&c.hi) }, k)
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    title: &str,
    y_label: &str,
    curves: &[(&str, Curve, RGBColor)],
) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let xmax = curves.iter().flat_map(|c| c.1.x.last().cloned()).fold(1.0, f64::max);
    let (ymin, ymax) = curves
        .iter()
        .flat_map(|c| c.1.lo.iter().chain(&c.1.hi))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let (ymin, ymax) = if ymin.is_finite() { (ymin, ymax.max(ymin + 1e-6)) } else { (0.0, 1.0) };
    let pad = (ymax - ymin) * 0.05;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..xmax, (ymin - pad)..(ymax + pad))
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(y_label)
        .x_label_formatter(&|v| if *v >= 1e6 { format!("{:.1}M", v / 1e6) } else { format!("{:.0}k", v / 1e3) })
        .draw()
        .map_err(|x| e(&x))?;
    for (name, c, color) in curves {
        let band: Vec<(f64, f64)> =
            c.x.iter()
                .zip(&c.hi)
                .map(|(&x, &y)| (x, y))
                .chain(c.x.iter().zip(&c.lo).rev().map(|(&x, &y)| (x, y)))
                .collect();
        if band.len() > 2 {
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2)))).map_err(|x| e(&x))?;
        }
        chart
            .draw_series(LineSeries::new(c.x.iter().cloned().zip(c.mean.iter().cloned()), color.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|x| e(&x))?;
    Ok(())
}

/// The metrics of `runs`; an error naming `whose` ("a run", "a run of GROUP") when one
/// has no lines yet.
fn read_runs(runs: &[PathBuf], whose: &str) -> Result<Vec<Vec<MetricsLine>>, String> {
    let data: Vec<Vec<MetricsLine>> = runs.iter().map(|r| read_run_metrics(r)).collect::<Result<_, _>>()?;
    if data.iter().any(|d| d.is_empty()) {
        return Err(format!("plot: {whose} has no metrics yet"));
    }
    Ok(data)
}

/// The white 1200 x 500 PNG canvas of `out`, with the built-in font registered.
fn canvas(out: &Path) -> Result<DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>, String> {
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| "plot: cannot load the built-in font".to_string())?;
    let root = BitMapBackend::new(out, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    Ok(root)
}

/// Writes the learning curves of `runs` (run folders; several = several seeds) to `out` (PNG).
pub fn plot(runs: &[PathBuf], out: &Path) -> Result<(), String> {
    if runs.is_empty() {
        return Err("plot: give at least one run folder".into());
    }
    let data = read_runs(runs, "a run")?;
    let root = canvas(out)?;
    let (left, right) = root.split_horizontally(600);
    let label = format!("{} run(s): mean, min-max band", runs.len());
    let (train_r, k) = binned(curve(&data, |l| Some(l.train_reward as f64)), MAX_POINTS);
    let eval_r = curve(&data, |l| l.eval.map(|e| e.reward as f64));
    let (train_s, _) = binned(curve(&data, |l| Some(l.train_success as f64)), MAX_POINTS);
    let eval_s = curve(&data, |l| l.eval.map(|e| e.s as f64));
    let train_name =
        if k > 1 { format!("training (sampled; mean of {k} iterations)") } else { "training (sampled)".to_string() };
    let mut rc = vec![(train_name.as_str(), train_r, BLUE)];
    let mut sc = vec![(train_name.as_str(), train_s, BLUE)];
    if !eval_r.x.is_empty() {
        rc.push(("evaluation (greedy)", eval_r, RED));
        sc.push(("evaluation (greedy)", eval_s, RED));
    }
    draw_panel(&left, &format!("team reward ({label})"), "episode team reward", &rc)?;
    draw_panel(&right, "success rate", "S %", &sc)?;
    root.present().map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(())
}

/// Colours of the groups in [`plot_groups`], in turn.
const PALETTE: [RGBColor; 8] = [
    BLUE,
    RED,
    RGBColor(0, 150, 0),
    RGBColor(230, 140, 0),
    MAGENTA,
    RGBColor(0, 170, 190),
    RGBColor(120, 60, 160),
    BLACK,
];

/// Writes one curve per group (name, its run folders: one per seed) to `out` (PNG):
/// the training reward (sampled actions) on the left, the periodic greedy
/// evaluation's reward on the right (training S % where no run evaluated), each
/// the mean over the group's runs with a min-max band. This is the paper's form
/// for its ablations: the groups of one experiment on one chart.
pub fn plot_groups(groups: &[(String, Vec<PathBuf>)], out: &Path) -> Result<(), String> {
    if groups.is_empty() || groups.iter().any(|(_, r)| r.is_empty()) {
        return Err("plot: give at least one group with at least one run folder".into());
    }
    let data: Vec<_> =
        groups.iter().map(|(name, runs)| read_runs(runs, &format!("a run of {name}"))).collect::<Result<_, _>>()?;
    let root = canvas(out)?;
    let (left, right) = root.split_horizontally(600);
    let (mut train, mut eval, mut train_s) = (vec![], vec![], vec![]);
    for (i, ((name, _), d)) in groups.iter().zip(&data).enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        train.push((name.as_str(), binned(curve(d, |l| Some(l.train_reward as f64)), MAX_POINTS).0, color));
        eval.push((name.as_str(), curve(d, |l| l.eval.map(|e| e.reward as f64)), color));
        train_s.push((name.as_str(), binned(curve(d, |l| Some(l.train_success as f64)), MAX_POINTS).0, color));
    }
    let seeds = data.iter().map(|d| d.len()).max().unwrap_or(0);
    draw_panel(&left, &format!("training reward (up to {seeds} seeds: mean, min-max)"), "episode team reward", &train)?;
    if eval.iter().all(|c| !c.1.x.is_empty()) {
        draw_panel(&right, "greedy evaluation reward", "episode team reward", &eval)?;
    } else {
        draw_panel(&right, "training success rate", "S %", &train_s)?;
    }
    root.present().map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder whose metrics.jsonl holds `iters` lines of training reward `reward(i)`.
    fn fake_run(dir: &Path, iters: u64, reward: impl Fn(u64) -> f32) {
        std::fs::create_dir_all(dir).unwrap();
        let lines: String = (1..=iters)
            .map(|i| {
                let l = MetricsLine {
                    iteration: i,
                    env_steps: i * 3200,
                    agents: 3,
                    time_s: i as f64,
                    env_steps_per_s: 3200.0,
                    rollout_s: 0.1,
                    update_s: 0.9,
                    train_reward: reward(i),
                    train_success: i as f32,
                    train_col: 1.0,
                    stats: Default::default(),
                    eval: None,
                };
                serde_json::to_string(&l).unwrap() + "\n"
            })
            .collect();
        std::fs::write(dir.join("metrics.jsonl"), lines).unwrap();
    }

    /// Pixels of `img` within 40 of `c` in every channel, in the left half.
    fn count_near(img: &image::RgbImage, c: RGBColor) -> usize {
        img.enumerate_pixels()
            .filter(|(x, _, p)| {
                *x < img.width() / 2 && p.0.iter().zip([c.0, c.1, c.2]).all(|(&a, b)| (a as i32 - b as i32).abs() < 40)
            })
            .count()
    }

    #[test]
    fn every_group_gets_its_own_curve_and_a_missing_run_is_named() {
        let base = std::env::temp_dir().join(format!("informarl-plot-groups-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        for s in 0..2 {
            fake_run(&base.join(format!("a{s}")), 50, |i| i as f32 + s as f32);
            fake_run(&base.join(format!("b{s}")), 50, |i| 100.0 - i as f32 - s as f32);
        }
        let group = |g: &str| (format!("group {g}"), (0..2).map(|s| base.join(format!("{g}{s}"))).collect::<Vec<_>>());
        let out = base.join("all.png");
        plot_groups(&[group("a"), group("b")], &out).unwrap();
        let img = image::open(&out).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (1200, 500));
        let (blue, red) = (count_near(&img, PALETTE[0]), count_near(&img, PALETTE[1]));
        assert!(blue > 200 && red > 200, "both groups' curves drawn: {blue} blue, {red} red pixels");
        // One group only: no red curve.
        plot_groups(&[group("a")], &out).unwrap();
        let red_one = count_near(&image::open(&out).unwrap().to_rgb8(), PALETTE[1]);
        assert!(red_one * 10 < red, "{red_one} red pixels with one group, {red} with two");
        // A run without metrics: an error naming its group, no panic.
        std::fs::create_dir_all(base.join("empty")).unwrap();
        std::fs::write(base.join("empty/metrics.jsonl"), "").unwrap();
        let e = plot_groups(&[group("a"), ("group c".into(), vec![base.join("empty")])], &out).unwrap_err();
        assert!(e.contains("group c"), "{e}");
        assert!(plot_groups(&[], &out).is_err());
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn long_curves_are_averaged_in_runs_and_short_ones_kept() {
        let n = 1000;
        let c = || Curve {
            x: (0..n).map(|i| i as f64).collect(),
            mean: (0..n).map(|i| (i % 2) as f64).collect(),
            lo: vec![-1.0; n],
            hi: (0..n).map(|i| i as f64 * 2.0).collect(),
        };
        let (b, k) = binned(c(), 400);
        assert_eq!(k, 3);
        assert_eq!(b.x.len(), 334);
        assert_eq!(b.x[0], 1.0); // mean of 0, 1, 2
        assert!((b.mean[0] - 1.0 / 3.0).abs() < 1e-12 && (b.mean[1] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((b.lo[5], b.hi[1]), (-1.0, 8.0));
        assert_eq!(*b.x.last().unwrap(), 999.0); // the last run holds one point
        let (same, k1) = binned(c(), 1000);
        assert_eq!((k1, same.x.len(), same.mean[1]), (1, n, 1.0));
    }
}
