//! Model fields on the grid or at given states: kernel regression, Péclet numbers,
//! drift and diffusion, the two-link parameters.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{to_py, ConfigError};
use crate::util::json_to_py;
use crate::Problem_;

pub(crate) fn kernel_regression(
    this: &Problem_,
    py: Python<'_>,
    states: PyReadonlyArrayDyn<f64>,
    accel: PyReadonlyArrayDyn<f64>,
    bandwidth: Option<Vec<f64>>,
    n0: f64,
) -> PyResult<Py<PyAny>> {
    let g = &this.problem.grid;
    let one = g.dofs == fp_core::Dofs::One;
    let xs = states.as_array();
    let av = accel.as_array();
    let sd = if one { 2usize } else { 4 };
    if xs.ndim() != 2 || xs.shape()[1] != sd {
        return Err(ConfigError::new_err(format!(
            "`states` must have shape (m, {sd}) for this grid, got {:?}",
            xs.shape()
        )));
    }
    let m = xs.shape()[0];
    let ok_a = if one {
        (av.ndim() == 1 && av.shape()[0] == m) || (av.ndim() == 2 && av.shape() == [m, 1])
    } else {
        av.ndim() == 2 && av.shape() == [m, 2]
    };
    if !ok_a {
        return Err(ConfigError::new_err(format!(
            "`accel` must have shape ({m}{}) to match `states`, got {:?}",
            if one { ",)" } else { ", 2)" },
            av.shape()
        )));
    }
    let x: Vec<[f64; 4]> = (0..m)
        .map(|i| {
            if one {
                [xs[[i, 0]], 0.0, xs[[i, 1]], 0.0]
            } else {
                [xs[[i, 0]], xs[[i, 1]], xs[[i, 2]], xs[[i, 3]]]
            }
        })
        .collect();
    let flat: Vec<f64> = av.iter().copied().collect();
    let a: Vec<[f64; 2]> = (0..m)
        .map(|i| {
            if one {
                [flat[i], 0.0]
            } else {
                [flat[2 * i], flat[2 * i + 1]]
            }
        })
        .collect();
    let bw = match bandwidth {
        None => None,
        Some(b) if b.len() == sd => Some(if one {
            [b[0], 0.0, b[1], 0.0]
        } else {
            [b[0], b[1], b[2], b[3]]
        }),
        Some(b) => {
            return Err(ConfigError::new_err(format!(
                "`bandwidth` needs {sd} values (one per axis), got {}",
                b.len()
            )))
        }
    };
    let problem = &this.problem;
    let f = py
        .detach(|| fp_core::identify::kernel::kernel_regression(problem, &x, &a, bw, n0))
        .map_err(|e| to_py(e, None))?;
    let shape: Vec<usize> = if one {
        vec![g.n[0], g.n[2]]
    } else {
        g.n.to_vec()
    };
    let mk = |v: Vec<f64>| ArrayD::from_shape_vec(IxDyn(&shape), v).unwrap();
    let (mut d33, mut d34, mut d44) = (Vec::new(), Vec::new(), Vec::new());
    for c in 0..g.cells() {
        let (i0, i1, i2, i3) = (
            c / (g.n[1] * g.n[2] * g.n[3]),
            (c / (g.n[2] * g.n[3])) % g.n[1],
            (c / g.n[3]) % g.n[2],
            c % g.n[3],
        );
        let xc = [
            g.centre(fp_core::Axis::ThetaH, i0),
            if g.n[1] > 1 {
                g.centre(fp_core::Axis::ThetaK, i1)
            } else {
                0.0
            },
            g.centre(fp_core::Axis::OmegaH, i2),
            if g.n[3] > 1 {
                g.centre(fp_core::Axis::OmegaK, i3)
            } else {
                0.0
            },
        ];
        let d = problem.model.diffusion(xc);
        d33.push(d.d33);
        d34.push(d.d34);
        d44.push(d.d44);
    }
    let out = PyDict::new(py);
    out.set_item("a3", mk(f.a3).into_pyarray(py))?;
    out.set_item("a4", mk(f.a4).into_pyarray(py))?;
    out.set_item("weight", mk(f.weight).into_pyarray(py))?;
    out.set_item("n_eff", mk(f.n_eff).into_pyarray(py))?;
    out.set_item("d33", mk(d33).into_pyarray(py))?;
    out.set_item("d34", mk(d34).into_pyarray(py))?;
    out.set_item("d44", mk(d44).into_pyarray(py))?;
    let bwv: Vec<f64> = if one {
        vec![f.bandwidth[0], f.bandwidth[2]]
    } else {
        f.bandwidth.to_vec()
    };
    out.set_item("bandwidth", bwv)?;
    Ok(out.into_any().unbind())
}

pub(crate) fn peclet_plane(
    this: &Problem_,
    py: Python<'_>,
    theta_h: f64,
    theta_k: f64,
) -> PyResult<Py<PyAny>> {
    let pp = fp_core::peclet::peclet_plane(&this.problem, theta_h, theta_k);
    let g = &this.problem.grid;
    let shape = vec![g.n[2], g.n[3]];
    let d = PyDict::new(py);
    d.set_item(
        "w_h",
        ArrayD::from_shape_vec(IxDyn(&shape), pp.w_h)
            .unwrap()
            .into_pyarray(py),
    )?;
    d.set_item(
        "w_k",
        ArrayD::from_shape_vec(IxDyn(&shape), pp.w_k)
            .unwrap()
            .into_pyarray(py),
    )?;
    d.set_item("theta_h", pp.theta_h)?;
    d.set_item("theta_k", pp.theta_k)?;
    Ok(d.into_any().unbind())
}

pub(crate) fn peclet_along(
    this: &Problem_,
    py: Python<'_>,
    states: PyReadonlyArrayDyn<f64>,
) -> PyResult<Py<PyAny>> {
    let xs = states_4(&states)?;
    let w = fp_core::peclet::peclet_along(&this.problem, &xs);
    let flat: Vec<f64> = w.iter().flat_map(|v| v.iter().copied()).collect();
    Ok(ArrayD::from_shape_vec(IxDyn(&[xs.len(), 2]), flat)
        .unwrap()
        .into_pyarray(py)
        .into_any()
        .unbind())
}

pub(crate) fn evaluate(
    this: &Problem_,
    py: Python<'_>,
    states: PyReadonlyArrayDyn<f64>,
) -> PyResult<Py<PyAny>> {
    let xs = states_4(&states)?;
    let n = xs.len();
    let m = &this.problem.model;
    let mut acc = Vec::with_capacity(2 * n);
    let mut dif = Vec::with_capacity(3 * n);
    for &x in &xs {
        acc.extend_from_slice(&m.accel(x));
        let d = m.diffusion(x);
        dif.extend_from_slice(&[d.d33, d.d34, d.d44]);
    }
    let d = PyDict::new(py);
    d.set_item(
        "accel",
        ArrayD::from_shape_vec(IxDyn(&[n, 2]), acc)
            .unwrap()
            .into_pyarray(py),
    )?;
    d.set_item(
        "diffusion",
        ArrayD::from_shape_vec(IxDyn(&[n, 3]), dif)
            .unwrap()
            .into_pyarray(py),
    )?;
    Ok(d.into_any().unbind())
}

pub(crate) fn two_link_parameters(this: &Problem_, py: Python<'_>) -> PyResult<Py<PyAny>> {
    let c = &this.problem.config;
    if c.model.kind != fp_core::config::ModelKind::TwoLink {
        return Err(ConfigError::new_err(format!(
            "`model.kind` = {:?}: two_link_parameters needs a \"two_link\" config",
            c.model.kind
        )));
    }
    let tl = fp_core::model::factory::two_link_parameters(&c.model).map_err(|e| to_py(e, None))?;
    let seg = |s: &fp_core::model::two_link::Segment| serde_json::json!({"mass": s.mass, "length": s.length, "com": s.com, "inertia": s.inertia});
    let torque = c
        .noise
        .torque_std
        .clone()
        .unwrap_or_else(|| tl.torque_std.to_vec());
    let v = serde_json::json!({
        "model": {
            "kind": "two_link",
            "gravity": tl.gravity,
            "thigh": seg(&tl.thigh),
            "shank": seg(&tl.shank),
            "hip": {"damping": tl.hip.damping, "stiffness": tl.hip.stiffness, "rest_angle": tl.hip.rest_angle},
            "knee": {
                "valve": tl.knee.valve,
                "flexion_damping": tl.knee.flexion_damping,
                "extension_damping": tl.knee.extension_damping,
                "blend_speed": tl.knee.blend_speed,
            },
        },
        "torque_std": torque,
    });
    json_to_py(py, &v)
}

/// The rows of a `(n, 4)` state array, or a `ConfigError` naming the shape it has.
fn states_4(states: &PyReadonlyArrayDyn<f64>) -> PyResult<Vec<[f64; 4]>> {
    let a = states.as_array();
    if a.ndim() != 2 || a.shape()[1] != 4 {
        return Err(ConfigError::new_err(format!(
            "`states` must have shape (n, 4), got {:?}",
            a.shape()
        )));
    }
    Ok(a.outer_iter().map(|r| [r[0], r[1], r[2], r[3]]).collect())
}
