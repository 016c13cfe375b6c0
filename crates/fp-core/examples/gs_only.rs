use fp_core::scheme::{angle_pass, AngleOrder, SchemeParams};
use fp_core::solver::gaussian_density;
use fp_core::Grid;
fn main() {
    let g = Grid::two_dof([64; 4], [-5.0, 5.0], [-5.0, 5.0]).unwrap();
    let mut p = gaussian_density(&g, [0.0; 4], [0.5, 0.5, 1.0, 1.0]);
    let t0 = std::time::Instant::now();
    for _ in 0..20 {
        angle_pass(
            &g,
            &mut p,
            0.0,
            AngleOrder::Forward,
            1.0,
            &SchemeParams::default(),
        );
    }
    println!("{:.4} s per pass", t0.elapsed().as_secs_f64() / 20.0);
}
