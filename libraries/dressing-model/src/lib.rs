//! Loading an MRD model file for the operators, with its joint columns mapped to dressflow's
//! joint order (a model trained on the HSI2020 CSVs orders joints alphabetically per arm).
use mrd::cross_view::ARD_THRESHOLD;
use mrd::file::{self, Header};
use mrd::model::Mrd;
use msg::{JointVector, JOINTS, JOINT_NAMES};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    File(#[from] mrd::file::ModelFileError),
    #[error("{path}: {problem}; train a model with `dressflow train`")]
    Unusable { path: String, problem: String },
}

/// A model ready for inference.
pub struct LoadedModel {
    pub header: Header,
    pub mrd: Mrd,
    /// `columns[c]` is the dressflow joint index of the model's view-0 column `c`.
    pub columns: Vec<usize>,
}

impl LoadedModel {
    pub fn load(path: &Path) -> Result<LoadedModel, ModelError> {
        let unusable = |problem: String| ModelError::Unusable {
            path: path.display().to_string(),
            problem,
        };
        let (header, params) = file::read(path)?;
        let columns = header
            .joint_names
            .iter()
            .map(|n| {
                JOINT_NAMES.iter().position(|j| j == n).ok_or_else(|| {
                    unusable(format!("its joint column `{n}` is not a Baxter arm joint"))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if columns.len() != JOINT_NAMES.len() || params.views.len() != 2 {
            return Err(unusable(format!(
                "expected 2 views with 14 joint columns, found {} views and {} joint columns",
                params.views.len(),
                columns.len()
            )));
        }
        let mrd = Mrd::new(params).map_err(|e| unusable(e.to_string()))?;
        Ok(LoadedModel {
            header,
            mrd,
            columns,
        })
    }

    /// Joint positions (dressflow order) as a view-0 observation.
    pub fn view0_from_joints(&self, positions: &JointVector, out: &mut [f64]) {
        for (o, &j) in out.iter_mut().zip(&self.columns) {
            *o = positions[j];
        }
    }

    /// A view-0 row as joint positions (dressflow order).
    pub fn joints_from_view0(&self, row: &[f64]) -> JointVector {
        let mut q = [0.0; JOINTS];
        for (&v, &j) in row.iter().zip(&self.columns) {
            q[j] = v;
        }
        q
    }

    /// The latent dims the joints depend on (shared with the WHILL or private to the joints),
    /// by [`ARD_THRESHOLD`].
    pub fn joint_dims(&mut self) -> Result<Vec<usize>, mrd::Error> {
        let (shared, joints, _) = mrd::cross_view::factorize_space(
            &self.mrd.input_sensitivity(0)?,
            &self.mrd.input_sensitivity(1)?,
            ARD_THRESHOLD,
        );
        let mut dims = [shared, joints].concat();
        dims.sort_unstable();
        Ok(dims)
    }

    /// The demonstration's joystick tilt per training row (the WHILL view's copies averaged),
    /// the reference a played trajectory's predictions are compared with.
    pub fn demonstrated_tilt(&self) -> Vec<f64> {
        let y = &self.mrd.params().views[1].y;
        (0..y.rows())
            .map(|r| y.row(r).iter().sum::<f64>() / y.cols().max(1) as f64)
            .collect()
    }
}
