//! The frame budget all deformables share (`DeformSettings::frame_budget_ms`).

use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

/// An app whose deformables share a frame budget of `ms`.
fn budget_app(ms: f32) -> App {
    app_with(DeformPlugins.set(DeformPlugin::default().with_frame_budget_ms(ms)))
}

/// `n` bars, ready, each with its top handle moved by `by(i)`.
fn bent_bars(app: &mut App, n: usize, by: impl Fn(usize) -> Vec3) -> Vec<Entity> {
    let bars: Vec<(Entity, Entity)> = (0..n)
        .map(|_| {
            let (bar, _, top, _) = spawn_bar(app);
            (bar, top)
        })
        .collect();
    until_idle(app);
    for (i, &(_, top)) in bars.iter().enumerate() {
        nudge(app, top, by(i));
    }
    bars.into_iter().map(|(bar, _)| bar).collect()
}

fn stats(app: &App, bars: &[Entity]) -> Vec<DeformableStats> {
    bars.iter()
        .map(|&b| *app.world().get::<DeformableStats>(b).unwrap())
        .collect()
}

#[test]
fn a_budget_of_nothing_deals_one_iteration_a_frame_and_every_deformable_converges() {
    let mut app = budget_app(0.0);
    let bars = bent_bars(&mut app, 6, |i| Vec3::X * (0.1 + 0.05 * i as f32));
    let (mut longest_wait, mut frames) = (0, 0);
    loop {
        app.update();
        frames += 1;
        let s = stats(&app, &bars);
        let dealt: u32 = s.iter().map(|s| s.iterations).sum();
        longest_wait = longest_wait.max(s.iter().map(|s| s.waiting_frames).max().unwrap());
        let due = bars.iter().any(|&b| {
            app.world()
                .get::<DeformableState>(b)
                .is_some_and(|s| s.is_ready() && !s.is_settled())
        });
        if !due {
            break;
        }
        assert_eq!(dealt, 1, "frame {frames}: {s:?}");
        assert!(frames < 20_000, "never converged");
    }
    // each waited at most the starvation limit plus its turn behind the others starving
    assert!(
        longest_wait <= 4 + bars.len() as u32,
        "waited {longest_wait} frames"
    );
    // and every bar reached the shape it reaches without a budget
    let mut free = crate::common::app();
    let free_bars = bent_bars(&mut free, 6, |i| Vec3::X * (0.1 + 0.05 * i as f32));
    until(&mut free, "convergence without a budget", |w| {
        free_bars
            .iter()
            .all(|&b| w.get::<DeformableState>(b).unwrap().is_settled())
    });
    for (&b, &f) in bars.iter().zip(&free_bars) {
        let d = max_distance(&positions(&app, b), &positions(&free, f));
        assert!(d < 2e-3, "{d}");
    }
}

#[test]
fn the_larger_decrease_is_served_first_and_the_smaller_is_not_starved() {
    let mut app = budget_app(0.0);
    let bars = bent_bars(&mut app, 2, |i| {
        if i == 0 {
            Vec3::X * 1e-4
        } else {
            Vec3::X * 0.4
        }
    });
    // the first frames measure both; then count who gets the iteration
    frames(&mut app, 2);
    let mut served = [0u32; 2];
    for _ in 0..20 {
        app.update();
        for (k, s) in stats(&app, &bars).iter().enumerate() {
            served[k] += s.iterations;
        }
    }
    assert!(served[1] > 2 * served[0], "{served:?}");
    assert!(served[0] >= 1, "the small one starved: {served:?}");
}

#[test]
fn without_a_budget_each_deformable_runs_its_own_iterations() {
    let mut app = app();
    let bars = bent_bars(&mut app, 3, |_| Vec3::X * 0.3);
    app.update();
    // all three solve in the same frame, each as far as its own settings take it
    for s in stats(&app, &bars) {
        assert!(s.iterations > 1, "{s:?}");
        assert_eq!(s.waiting_frames, 0);
    }
}
