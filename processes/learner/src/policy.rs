//! `pushq-learner policy`: a table's learned policy as one PNG without a viewer: the value
//! map of every relative cell (left) and the greedy action of the cells around the tool
//! (right, one arrow per visited cell), from `pushq_learning::policy`.

use anyhow::{Context, Result, anyhow};
use clap::Args;
use plotters::prelude::*;
use pushq_learning::policy::{self, Policy, colour};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PolicyArgs {
    /// Table folder (q.npy + meta.toml), e.g. runs/learner.
    #[arg(long, value_name = "DIR", default_value = "runs/learner")]
    table: PathBuf,
    /// PNG to write.
    #[arg(long, value_name = "FILE", default_value = "policy.png")]
    out: PathBuf,
    /// Relative cells drawn in the greedy field: -R..=R on both axes.
    #[arg(long, value_name = "R", default_value_t = 12,
          value_parser = pushq_process::values::count(1i32, 100, "cells"))]
    radius: i32,
}

const MAP_SCALE: u32 = 2;
const CELL_PX: i32 = 24;
const MARGIN: i32 = 40;

pub fn run(args: PolicyArgs) -> Result<()> {
    let p = policy::load(&args.table, args.radius)
        .with_context(|| format!("{}: reading the table", args.table.display()))?;
    pushq_reproduce::plot::load_font()?;
    draw(&p, args.radius, &args)
        .map_err(|e| anyhow!("{}: drawing the policy: {e}", args.out.display()))?;
    println!(
        "{}: value map {}x{} cells, greedy field of {} visited cells within {} of the tool (table of {} steps)",
        args.out.display(),
        p.width,
        p.height,
        p.field.len(),
        args.radius,
        p.meta.steps
    );
    Ok(())
}

fn draw(p: &Policy, radius: i32, args: &PolicyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let (map_w, map_h) = (p.width * MAP_SCALE, p.height * MAP_SCALE);
    let side = (2 * radius + 1) * CELL_PX;
    let width = map_w as i32 + side + 3 * MARGIN;
    let height = (map_h as i32).max(side) + 2 * MARGIN;
    let root = BitMapBackend::new(&args.out, (width as u32, height as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = ("sans-serif", 18).into_font();
    root.draw(&Text::new(
        "value map: best action's value of each ball cell − tool cell (dx right, dy down; grey: never visited)",
        (MARGIN, 12),
        title.clone(),
    ))?;
    // Value map: one MAP_SCALE square per relative cell.
    let rgb = p.value_rgb();
    for y in 0..p.height {
        for x in 0..p.width {
            let i = ((y * p.width + x) * 3) as usize;
            let c = RGBColor(rgb[i], rgb[i + 1], rgb[i + 2]);
            let (x0, y0) = (
                MARGIN + (x * MAP_SCALE) as i32,
                MARGIN + (y * MAP_SCALE) as i32,
            );
            root.draw(&Rectangle::new(
                [(x0, y0), (x0 + MAP_SCALE as i32, y0 + MAP_SCALE as i32)],
                c.filled(),
            ))?;
        }
    }
    // The tool's own cell (dx = dy = 0) marked on the map.
    let (cx, cy) = (
        MARGIN + (p.width / 2 * MAP_SCALE) as i32,
        MARGIN + (p.height / 2 * MAP_SCALE) as i32,
    );
    root.draw(&Circle::new((cx, cy), 4, BLACK.stroke_width(2)))?;

    // Greedy field: an arrow per visited cell, coloured by its value.
    let ox = 2 * MARGIN + map_w as i32;
    root.draw(&Text::new(
        format!("greedy action within {radius} cells of the tool (centre)"),
        (ox, MARGIN - 18),
        ("sans-serif", 15).into_font(),
    ))?;
    // Grey ground: the ramp's mid values are white.
    root.draw(&Rectangle::new(
        [(ox, MARGIN), (ox + side, MARGIN + side)],
        RGBColor(150, 150, 150).filled(),
    ))?;
    let (lo, hi) = p
        .field
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), g| {
            (lo.min(g.value), hi.max(g.value))
        });
    let centre = |dx: i32, dy: i32| {
        (
            ox + (dx + radius) * CELL_PX + CELL_PX / 2,
            MARGIN + (dy + radius) * CELL_PX + CELL_PX / 2,
        )
    };
    let tool = centre(0, 0);
    root.draw(&Circle::new(tool, CELL_PX / 2, BLACK.filled()))?;
    for g in &p.field {
        let (x, y) = centre(g.dx, g.dy);
        let d = g.action.direction().normalize() * f64::from(CELL_PX) * 0.42;
        let tip = (x + d.x.round() as i32, y + d.y.round() as i32);
        let tail = (x - d.x.round() as i32, y - d.y.round() as i32);
        let [r, gr, b] = colour(g.value, lo, hi);
        let style = RGBColor(r, gr, b).mix(1.0).stroke_width(2);
        root.draw(&PathElement::new(vec![tail, tip], style))?;
        root.draw(&Circle::new(tip, 2, style))?;
    }
    root.present()?;
    Ok(())
}
