//! The rig in the device's layouts (CSR tables, packed skeleton, optional vertex subset), built
//! on the host.

use std::borrow::Cow;

use super::{u32_of, MHR_KEYPOINTS, NO_PARENT, SKEL_STRIDE};
use crate::mhr::rig::{MhrError, MhrRig, CORRECTIVE_SKIPPED_JOINTS, PARAMS_PER_JOINT};

/// Compressed sparse rows: row `r`'s entries are the `(column, weight bits)` word pairs
/// `ent[2k], ent[2k + 1]` for `k` in `ptr[r]..ptr[r + 1]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Csr {
    /// Row starts, length rows + 1.
    pub ptr: Vec<u32>,
    /// Interleaved column and `f32::to_bits` weight per entry.
    pub ent: Vec<u32>,
}

impl Csr {
    /// Builds the rows from `(column, weight)` lists.
    pub fn from_rows<R, I>(what: &str, rows: R) -> Result<Self, MhrError>
    where
        R: IntoIterator<Item = I>,
        I: IntoIterator<Item = (usize, f32)>,
    {
        let mut ptr = vec![0u32];
        let mut ent = Vec::new();
        for row in rows {
            for (c, w) in row {
                ent.push(u32_of(what, c)?);
                ent.push(w.to_bits());
            }
            ptr.push(u32_of(what, ent.len() / 2)?);
        }
        if ent.is_empty() {
            // An empty table still needs one whole entry to bind; no row points at it.
            ent.extend([0, 0]);
        }
        Ok(Self { ptr, ent })
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.ptr.len().saturating_sub(1)
    }

    /// Number of entries the rows hold.
    pub fn nnz(&self) -> usize {
        self.ptr.last().map_or(0, |&n| n as usize)
    }

    /// Entries of row `r` as `(column, weight)`.
    pub fn row(&self, r: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (a, b) = (self.ptr[r] as usize, self.ptr[r + 1] as usize);
        (a..b).map(move |k| (self.ent[2 * k] as usize, f32::from_bits(self.ent[2 * k + 1])))
    }
}

/// Which rig vertices the device computes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum VertexSet {
    /// Every vertex.
    #[default]
    All,
    /// Only the vertices the kept keypoint rows read (for the decoder's intermediate layers);
    /// the corrective rows, blendshapes and skinning of all others are left out at upload.
    KeypointSupport,
}

/// How a rig is laid out on the device.
#[derive(Clone, Copy, Debug, Default)]
pub struct UploadOptions {
    /// Vertices to compute.
    pub vertices: VertexSet,
    /// Keypoint rows to keep (the first ones); `None` keeps `min(70, R)` (MHR70).
    pub keypoint_rows: Option<usize>,
}

/// The rig in the device's layouts, on the host (what [`super::GpuRig::upload`] sends).
#[derive(Clone, Debug)]
pub struct PackedRig<'a> {
    /// Joints J.
    pub joints: usize,
    /// Model parameters N.
    pub model_params: usize,
    /// Identity shapes I.
    pub identity_count: usize,
    /// Expression shapes E.
    pub expr_count: usize,
    /// Corrective hidden units H.
    pub hidden: usize,
    /// Corrective features F = 6·(J − 2).
    pub features: usize,
    /// Rig vertex of each device vertex slot, ascending.
    pub vertex_ids: Vec<u32>,
    /// Template `[Vs·3]`.
    pub base: Cow<'a, [f32]>,
    /// Identity shapes `[I, Vs·3]`.
    pub identity_basis: Cow<'a, [f32]>,
    /// Expression shapes `[E, Vs·3]`.
    pub expr_basis: Cow<'a, [f32]>,
    /// Parameter transform, 7·J rows over the N model parameters.
    pub param_transform: Csr,
    /// Per joint 16 floats: offset (3), unused, pre-rotation (4), inverse bind pose (8).
    pub skeleton: Vec<f32>,
    /// Parent per joint, `u32::MAX` for the root.
    pub parents: Vec<u32>,
    /// Sparse corrective layer, H rows over F features.
    pub corr_sparse: Csr,
    /// Dense corrective layer `[Vs·3, H]`.
    pub corr_dense: Cow<'a, [f32]>,
    /// Skinning, one row per vertex slot over joints.
    pub skin: Csr,
    /// Kept keypoint rows; columns below Vs are vertex slots, the rest joints (`c − Vs`).
    pub keypoints: Option<Csr>,
}

impl<'a> PackedRig<'a> {
    /// Lays the rig out for the device (no device needed).
    pub fn new(rig: &'a MhrRig, options: &UploadOptions) -> Result<Self, MhrError> {
        check_consistent(rig)?;
        let j = rig.joints();
        let v = rig.vertices;
        let reg = rig.keypoints.as_ref();
        let kp_rows = match (options.keypoint_rows, reg) {
            (Some(n), Some(r)) if n > r.rows.len() => {
                return Err(MhrError::Unsupported(format!(
                    "{n} keypoint rows asked for, the regressor has {}",
                    r.rows.len()
                )))
            }
            (Some(n), Some(_)) => n,
            (Some(n), None) if n > 0 => {
                return Err(MhrError::Unsupported(format!(
                    "{n} keypoint rows asked for, the rig has no keypoint regressor"
                )))
            }
            (_, Some(r)) => r.rows.len().min(MHR_KEYPOINTS),
            (_, None) => 0,
        };
        let subset: Option<Vec<u32>> = match options.vertices {
            VertexSet::All => None,
            VertexSet::KeypointSupport => {
                let reg = reg.filter(|_| kp_rows > 0).ok_or_else(|| {
                    MhrError::Unsupported(
                        "skinning only the keypoints' vertices needs a keypoint regressor with at least one kept row"
                            .into(),
                    )
                })?;
                let mut ids: Vec<usize> =
                    reg.rows[..kp_rows].iter().flatten().map(|&(c, _)| c).filter(|&c| c < v).collect();
                ids.sort_unstable();
                ids.dedup();
                Some(ids.into_iter().map(|c| u32_of("vertex", c)).collect::<Result<_, _>>()?)
            }
        };
        let vertex_ids: Vec<u32> = match &subset {
            Some(ids) => ids.clone(),
            None => (0..v).map(|c| u32_of("vertex", c)).collect::<Result<_, _>>()?,
        };
        let vs = vertex_ids.len();
        // Gathers the three coordinates of every kept vertex out of `[rows, V·3]` data.
        let gather = |data: &'a [f32], rows: usize| -> Cow<'a, [f32]> {
            match &subset {
                None => Cow::Borrowed(data),
                Some(ids) => Cow::Owned(
                    (0..rows)
                        .flat_map(|r| {
                            ids.iter().flat_map(move |&i| (0..3).map(move |d| data[(r * v + i as usize) * 3 + d]))
                        })
                        .collect(),
                ),
            }
        };
        let base = gather(&rig.base_shape, 1);
        let identity_basis = gather(&rig.identity_basis, rig.identity_count);
        let expr_basis = gather(&rig.expr_basis, rig.expr_count);
        let hidden = rig.correctives.hidden;
        let corr_dense = match &subset {
            None => Cow::Borrowed(&rig.correctives.dense[..]),
            Some(ids) => Cow::Owned(
                ids.iter()
                    .flat_map(|&i| {
                        (0..3).flat_map(move |d| {
                            rig.correctives.dense[(3 * i as usize + d) * hidden..(3 * i as usize + d + 1) * hidden]
                                .iter()
                                .copied()
                        })
                    })
                    .collect(),
            ),
        };

        let n = rig.model_params;
        let param_transform = Csr::from_rows(
            "parameter transform column",
            rig.param_transform.chunks_exact(n.max(1)).take(PARAMS_PER_JOINT * j).map(|row| {
                row.iter().enumerate().filter(|(_, w)| **w != 0.0).map(|(c, w)| (c, *w)).collect::<Vec<_>>()
            }),
        )?;
        let sk = &rig.skeleton;
        let mut skeleton = Vec::with_capacity(SKEL_STRIDE * j);
        for i in 0..j {
            skeleton.extend_from_slice(&sk.offsets[i]);
            skeleton.push(0.0);
            skeleton.extend_from_slice(&sk.prerotations[i]);
            skeleton.extend_from_slice(&rig.skinning.inverse_bind_pose[i]);
        }
        let parents =
            sk.parents.iter().map(|p| p.map_or(Ok(NO_PARENT), |p| u32_of("parent", p))).collect::<Result<_, _>>()?;

        let mut by_hidden: Vec<Vec<(usize, f32)>> = vec![Vec::new(); hidden];
        for &(h, f, w) in &rig.correctives.sparse {
            by_hidden[h].push((f, w));
        }
        let corr_sparse = Csr::from_rows("corrective feature", by_hidden)?;

        let inf = &rig.skinning.influences;
        let st = &rig.skinning.vertex_start;
        let skin = Csr::from_rows(
            "skin joint",
            vertex_ids.iter().map(|&i| inf[st[i as usize]..st[i as usize + 1]].iter().map(|x| (x.joint, x.weight))),
        )?;

        let keypoints = match reg {
            Some(reg) if kp_rows > 0 => {
                let slot = |c: usize| -> usize {
                    if c >= v {
                        vs + (c - v)
                    } else {
                        // Every kept row's vertices are in the subset by construction.
                        vertex_ids.binary_search(&(c as u32)).unwrap_or(0)
                    }
                };
                Some(Csr::from_rows(
                    "keypoint column",
                    reg.rows[..kp_rows].iter().map(|row| row.iter().map(|&(c, w)| (slot(c), w))),
                )?)
            }
            _ => None,
        };

        Ok(Self {
            joints: j,
            model_params: n,
            identity_count: rig.identity_count,
            expr_count: rig.expr_count,
            hidden,
            features: rig.correctives.features,
            vertex_ids,
            base,
            identity_basis,
            expr_basis,
            param_transform,
            skeleton,
            parents,
            corr_sparse,
            corr_dense,
            skin,
            keypoints,
        })
    }

    /// Vertex slots Vs the device computes.
    pub fn vertices(&self) -> usize {
        self.vertex_ids.len()
    }
}

/// Refuses a rig whose public fields disagree with each other (a loaded rig always agrees; a rig
/// built by hand may not), so packing never indexes out of range.
fn check_consistent(rig: &MhrRig) -> Result<(), MhrError> {
    let (j, v, n) = (rig.joints(), rig.vertices, rig.model_params);
    let c = &rig.correctives;
    let sk = &rig.skeleton;
    let sizes = [
        ("base_shape", rig.base_shape.len(), 3 * v),
        ("identity_basis", rig.identity_basis.len(), rig.identity_count * 3 * v),
        ("expr_basis", rig.expr_basis.len(), rig.expr_count * 3 * v),
        ("param_transform", rig.param_transform.len(), PARAMS_PER_JOINT * j * n),
        ("skeleton.offsets", sk.offsets.len(), j),
        ("skeleton.prerotations", sk.prerotations.len(), j),
        ("skinning.inverse_bind_pose", rig.skinning.inverse_bind_pose.len(), j),
        ("skinning.vertex_start", rig.skinning.vertex_start.len(), v + 1),
        ("correctives.dense", c.dense.len(), 3 * v * c.hidden),
        ("correctives.features", c.features, 6 * j.saturating_sub(CORRECTIVE_SKIPPED_JOINTS)),
    ];
    for (what, got, want) in sizes {
        if got != want {
            return Err(MhrError::Unsupported(format!("rig field {what} holds {got} values, expected {want}")));
        }
    }
    let bad = |what: &str| Err(MhrError::Unsupported(format!("rig field {what} indexes out of range")));
    if j < CORRECTIVE_SKIPPED_JOINTS + 1 || sk.parents.iter().enumerate().any(|(i, p)| p.is_some_and(|p| p >= i)) {
        return bad("skeleton.parents");
    }
    let st = &rig.skinning.vertex_start;
    if st.windows(2).any(|w| w[0] > w[1]) || st.last() != Some(&rig.skinning.influences.len()) {
        return bad("skinning.vertex_start");
    }
    if rig.skinning.influences.iter().any(|x| x.joint >= j || x.vertex >= v) {
        return bad("skinning.influences");
    }
    if c.sparse.iter().any(|&(h, f, _)| h >= c.hidden || f >= c.features) {
        return bad("correctives.sparse");
    }
    if let Some(reg) = &rig.keypoints {
        if reg.columns != v + j || reg.rows.iter().flatten().any(|&(col, _)| col >= v + j) {
            return bad("keypoints");
        }
    }
    Ok(())
}
