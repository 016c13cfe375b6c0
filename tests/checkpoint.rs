//! Checkpoints: a solve stopped at any step and restored from its checkpoint gives
//! bitwise the frames and summary of a run that never stopped — on a fixed grid with
//! the over-the-swing limit state (forward solve and two barrier solves), on the moving
//! frame, for coloured noise (the telegraph rate is part of the state), and between
//! joined Strang steps (the owed angle half step is part of the state).

use std::ops::ControlFlow;
use std::path::Path;

use fp_core::config::Config;
use fp_core::problem::Problem;
use fp_core::run::{solve_checkpointed, Checkpoint, Checkpointing, SolveSummary};

fn problem(text: &str) -> Problem {
    Config::from_toml_str(text)
        .unwrap()
        .build(Path::new("."))
        .unwrap()
}

fn data(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../tests/data/{name}")),
    )
    .unwrap()
}

/// The frames (every observable, bit for bit) and the summary without its timings.
type Run = (Vec<Vec<u64>>, serde_json::Value);

fn fingerprint(frames: Vec<Vec<u64>>, s: &SolveSummary) -> Run {
    let mut v = serde_json::to_value(s).unwrap();
    v.as_object_mut().unwrap().remove("timing");
    if let Some(ls) = v.pointer_mut("/limit_state/over_swing") {
        ls.as_object_mut().unwrap().remove("wall_s");
    }
    if let Some(fp) = v.pointer_mut("/first_passage/solves") {
        for s in fp.as_array_mut().unwrap() {
            s.as_object_mut().unwrap().remove("wall_s");
        }
    }
    (frames, v)
}

fn bits(f: &fp_core::run::Frame) -> Vec<u64> {
    let o = f.obs;
    let mut out = vec![f.index as u64, f.t.to_bits()];
    for v in [&o.p_theta, &o.p_theta_h, &o.p_theta_k, &o.p_omega] {
        out.extend(v.iter().map(|x| x.to_bits()));
    }
    out.extend(o.mean.iter().map(|x| x.to_bits()));
    out
}

/// Run `p`, stopping at each step in `stops` (progress count) and resuming from the
/// checkpoint written there; returns the frames handed out (later ones replacing
/// earlier ones of the same index, as a store's chunks would) and the summary.
fn run_with_stops(p: &Problem, stops: &[usize]) -> Run {
    let mut frames: Vec<Vec<u64>> = Vec::new();
    let mut resume: Option<Checkpoint> = None;
    let mut stops = stops.iter().copied().peekable();
    loop {
        let stop_at = stops.next();
        let mut saved: Option<Checkpoint> = None;
        let mut on_frame = |f: &fp_core::run::Frame| {
            let b = bits(f);
            if f.index < frames.len() {
                frames[f.index] = b;
            } else {
                assert_eq!(f.index, frames.len(), "frames in order");
                frames.push(b);
            }
            Ok(())
        };
        let mut on_step = |s: &fp_core::solver::StepInfo| {
            if Some(s.step) == stop_at {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        };
        let mut due = |s: &fp_core::solver::StepInfo| s.step % 5 == 0;
        let mut save = |c: &Checkpoint| {
            saved = Some(c.clone());
            Ok(())
        };
        let ck = Checkpointing {
            resume: resume.take(),
            due: &mut due,
            save: &mut save,
        };
        match solve_checkpointed(p, None, &mut on_frame, &mut on_step, Some(ck)) {
            Ok(s) => {
                assert!(stop_at.is_none(), "the run passed its stop {stop_at:?}");
                return fingerprint(frames, &s);
            }
            Err(fp_core::FpError::Interrupted { steps, .. }) => {
                assert_eq!(Some(steps), stop_at);
                let c = saved.expect("a stop writes a checkpoint");
                assert_eq!(c.progress.step, steps);
                resume = Some(c);
            }
            Err(e) => panic!("{e}"),
        }
    }
}

fn check(text: &str, stops: &[usize]) {
    let p = problem(text);
    let whole = run_with_stops(&p, &[]);
    let total = p.total_steps();
    assert!(stops.iter().all(|&s| s < total));
    let stopped = run_with_stops(&p, stops);
    assert_eq!(whole.0.len(), stopped.0.len());
    for (i, (a, b)) in whole.0.iter().zip(&stopped.0).enumerate() {
        assert!(a == b, "frame {i} differs after the stops {stops:?}");
    }
    assert_eq!(
        whole.1, stopped.1,
        "summary differs after the stops {stops:?}"
    );
}

/// The checkpoint written when a run of `p` stops after step `step`.
fn checkpoint_at(p: &Problem, step: usize) -> Checkpoint {
    let mut saved = None;
    let mut save = |c: &Checkpoint| {
        saved = Some(c.clone());
        Ok(())
    };
    let ck = Checkpointing {
        resume: None,
        due: &mut |_| false,
        save: &mut save,
    };
    let mut on_step = |s: &fp_core::solver::StepInfo| {
        if s.step == step {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let r = solve_checkpointed(p, None, &mut |_| Ok(()), &mut on_step, Some(ck));
    assert!(matches!(r, Err(fp_core::FpError::Interrupted { .. })));
    saved.expect("a stop writes a checkpoint")
}

/// Fixed grid, limit state over the swing: stops in the forward solve, on a save step,
/// and in both barrier solves (30 steps each).
#[test]
fn fixed_grid_over_swing_resumes_bitwise() {
    let text = data("small_swing.toml").replace("t_end = 0.1", "t_end = 0.15")
        + "definition = \"over_swing\"\n";
    let p = problem(&text);
    assert_eq!(
        p.total_steps(),
        45,
        "15 forward steps and two barrier solves"
    );
    check(&text, &[3, 10, 16, 29, 31, 44]);
}

/// The moving frame: the box path, the sheared model and the exit edges come back.
#[test]
fn moving_frame_resumes_bitwise() {
    let text = data("small_swing_moving.toml");
    let p = problem(&text);
    check(&text, &[1, 4, 7, p.total_steps() - 1]);
}

/// Coloured noise: the telegraph rate is part of the state.
#[test]
fn telegraph_resumes_bitwise() {
    let text = data("small_swing.toml").replace(
        "kind = \"white\"",
        "kind = \"colored\"\ntau_c = 0.05\ninitial_rate = \"consistent\"",
    );
    check(&text, &[1, 2, 6]);
}

/// Joined Strang steps (`high_order`, a frame every 5 steps): a stop between two joined
/// steps stores the owed angle half step, and the run goes on bitwise; a frame's step
/// owes none. On a moving frame updated every 3 steps, each update first takes the
/// owed half step.
#[test]
fn joined_strang_steps_resume_bitwise() {
    let fixed = data("small_swing.toml").replace(
        "dt = 0.01",
        "dt = 0.01\nscheme = \"high_order\"\nsave_every = 0.05",
    );
    let p = problem(&fixed);
    assert!(checkpoint_at(&p, 3).solver.scalars.owed_half_step.is_some());
    assert!(checkpoint_at(&p, 5).solver.scalars.owed_half_step.is_none());
    check(&fixed, &[1, 3, 7]);
    let moving = data("small_swing_moving.toml")
        .replace("dt = 0.01", "dt = 0.01\nsave_every = 0.05")
        .replace(
            "frame = \"moving\"",
            "frame = \"moving\"\nframe_update_every = 3",
        );
    let p = problem(&moving);
    assert!(checkpoint_at(&p, 4).solver.scalars.owed_half_step.is_some());
    check(&moving, &[2, 3, 4, 8]);
}

/// A checkpoint of another problem is refused by the solver, not silently used.
#[test]
fn a_checkpoint_of_another_grid_is_refused() {
    let a = problem(&data("small_swing.toml"));
    let b =
        problem(&data("small_swing.toml").replace("n = [16, 16, 10, 10]", "n = [16, 16, 10, 12]"));
    let saved = Some(checkpoint_at(&a, 2));
    let ck = Checkpointing {
        resume: saved,
        due: &mut |_| false,
        save: &mut |_| Ok(()),
    };
    let e = solve_checkpointed(
        &b,
        None,
        &mut |_| Ok(()),
        &mut |_| ControlFlow::Continue(()),
        Some(ck),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("checkpoint") && e.contains("grid size"), "{e}");
}
