//! `surgforge_sim._native`: the environment ([`surgforge_sim::Env`]) as a Python class. The
//! Gymnasium wrapper (`surgforge_sim.SurgforgeEnv`, python/surgforge_sim/__init__.py) turns its
//! bytes into numpy arrays and its metrics into the `info` dict.

use std::path::PathBuf;

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use surgforge_contract::{STATE_NAMES, ToolState};
use surgforge_sim::{Env, SimParams};

/// One environment on one scene directory.
#[pyclass(name = "Env", module = "surgforge_sim._native")]
struct PyEnv {
    env: Env,
}

/// (rgb bytes, depth bytes as little-endian u16, state)
type Frame<'py> = (Bound<'py, PyBytes>, Bound<'py, PyBytes>, Vec<f32>);
/// A step's result: (rgb, depth, state, done, metrics JSON).
type StepResult<'py> = (Bound<'py, PyBytes>, Bound<'py, PyBytes>, Vec<f32>, bool, String);

fn frame<'py>(py: Python<'py>, env: &mut Env) -> Frame<'py> {
    let state = env.state().0.to_vec();
    let f = env.render();
    let depth: Vec<u8> = f.depth_mm.iter().flat_map(|v| v.to_le_bytes()).collect();
    (PyBytes::new(py, &f.rgb), PyBytes::new(py, &depth), state)
}

#[pymethods]
impl PyEnv {
    /// `Env(scene_dir, params_json=None)`: the scene stage directory (or a dataset's
    /// scenes/<patient>/, or a variant under it) and the environment's parameters as JSON (the
    /// fields of surgforge-sim's SimParams; defaults for the rest).
    #[new]
    #[pyo3(signature = (scene_dir, params_json=None))]
    fn new(scene_dir: PathBuf, params_json: Option<&str>) -> PyResult<Self> {
        let params: SimParams = match params_json {
            Some(j) => serde_json::from_str(j).map_err(|e| PyValueError::new_err(format!("params: {e}")))?,
            None => SimParams::default(),
        };
        let env = Env::load(&scene_dir, params).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(PyEnv { env })
    }

    /// Starts an episode (seeded randomisation) at the start poses, or at `state` (16 values);
    /// returns (rgb, depth, state).
    #[pyo3(signature = (seed, state=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64, state: Option<Vec<f32>>) -> PyResult<Frame<'py>> {
        match state {
            None => {
                self.env.reset(seed);
            }
            Some(s) => {
                let s: [f32; 16] = s
                    .try_into()
                    .map_err(|v: Vec<f32>| PyValueError::new_err(format!("a state has 16 values, not {}", v.len())))?;
                self.env.reset_to(seed, &ToolState(s));
            }
        }
        Ok(frame(py, &mut self.env))
    }

    /// One control step with a 16-value action; returns (rgb, depth, state, done, metrics JSON).
    /// With `render=False` the images are empty bytes.
    #[pyo3(signature = (action, render=true))]
    fn step<'py>(&mut self, py: Python<'py>, action: Vec<f32>, render: bool) -> PyResult<StepResult<'py>> {
        let a: [f32; 16] = action
            .try_into()
            .map_err(|v: Vec<f32>| PyValueError::new_err(format!("an action has 16 values, not {}", v.len())))?;
        let info = self.env.step_for(&ToolState(a), 1.0 / self.env.params().control_hz);
        let json = serde_json::to_string(&info).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let (rgb, depth, state) = if render {
            frame(py, &mut self.env)
        } else {
            (PyBytes::new(py, &[]), PyBytes::new(py, &[]), self.env.state().0.to_vec())
        };
        Ok((rgb, depth, state, info.done, json))
    }

    /// The episode's metrics so far, as JSON.
    fn metrics(&self) -> PyResult<String> {
        serde_json::to_string(&self.env.metrics()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The parameters in force, as JSON.
    fn params(&self) -> PyResult<String> {
        serde_json::to_string(self.env.params()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The start state (tools at their start poses, jaws open).
    fn start_state(&self) -> Vec<f32> {
        self.env.start_state().0.to_vec()
    }

    /// The workspace box, ((x, y, z) low, (x, y, z) high), scene mm.
    fn workspace(&self) -> ([f64; 3], [f64; 3]) {
        self.env.workspace()
    }

    /// The scene's cutting path, scene mm.
    fn cutting_path(&self) -> Vec<[f64; 3]> {
        self.env.scene().cutting_path.clone()
    }

    #[getter]
    fn width(&self) -> u32 {
        self.env.params().width
    }

    #[getter]
    fn height(&self) -> u32 {
        self.env.params().height
    }

    #[getter]
    fn scene_id(&self) -> String {
        self.env.scene().scene_id.clone()
    }
}

/// The names of the 16 state values, in order.
#[pyfunction]
fn state_names() -> Vec<&'static str> {
    STATE_NAMES.to_vec()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEnv>()?;
    m.add_function(wrap_pyfunction!(state_names, m)?)?;
    Ok(())
}
