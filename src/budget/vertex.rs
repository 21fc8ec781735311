//! Vertex budgets (ALGORITHM.md section 6): the scene's vertex target split across meshes by their budget
//! importance `B(M)`, capped at each mesh's own vertex count, with what capped meshes cannot use shared
//! again among the others (water-filling), and never below a floor.
//!
//! **Budget exponent** (a documented deviation; [`BudgetOptions::exponent`]). ALGORITHM.md and the paper
//! split `K_M ∝ B(M)`. meshlight splits `K_M ∝ B(M)^a V_M^(1-a)` with `a = 0.25` by default (`a = 1` is
//! the paper's rule, `a = 0` a uniform reduction). Why a blend: a mesh's share of the image error is
//! about `B(M) d_M(K_M)`, its importance times its geometric error at `K_M` vertices, and for a smooth
//! surface the distance error falls like `d_M(K) = C_M / K` (edge length squared). Minimising
//! `sum B(M) C_M / K_M` under `sum K_M = K` gives `K_M ∝ sqrt(B(M) C_M)` (the classic rate allocation),
//! and taking the mesh's own tessellation as the measure of its detail, `C_M ∝ V_M`, gives `a = 0.5`.
//! `K_M ∝ B(M)` is the optimum only for an error that falls like `log K`; it over-feeds the most important
//! mesh, which the paper reports itself (figure 13(c): the shadow-casting hairball took 85% of the budget
//! and the visible statue was over-reduced). Why 0.25 and not 0.5: measured on eight scenes of different
//! kinds (`tools/fidelity.rs`, README: five generated scenes and the figure-1 scene under a point light,
//! a large panel and an environment map; 512 spp, two seeds, 95%), `a = 0.25` has the lowest image error
//! over the scenes (geometric mean 0.975x the RMSE and 0.960x the FLIP of `a = 0.5`; `a = 0` 1.46x /
//! 1.26x, `a = 1` 1.47x / 1.33x, the authors' [`BudgetRule::Fraction`] 2.0x / 1.6x), and it is the one
//! rule with which full mode beats the geometric baseline on all eight; `a = 0.5` is better where
//! several visible objects differ in complexity (1.45x lower RMSE on `objects`) and worse under soft and
//! environment light (the caster's shadow needs more than its importance says: `figure1-env` 1.42x).
//! `V_M` here is the mesh's cap (its vertex count, or its exact proxy's).
//!
//! The target `K` counts only reducible meshes (more than the vertex threshold); small meshes are kept
//! whole and are not passed here. A mesh with `B(M) = 0` gets the floor, or nothing when invisible meshes
//! are culled. Shares are rounded by largest remainder, so the budgets sum to `K` exactly unless caps or
//! floors make that impossible, which the result says.

use serde::Serialize;

/// One reducible mesh: its vertex count, its budget importance `B(M)`, and the fewest vertices it can be
/// reduced to (0 when not known): what legal collapses cannot take it below, e.g. a mesh with locked
/// seam corners or non-manifold parts. A mesh is never budgeted below its floor, and what it cannot
/// give up is shared out of the others' budgets (the same water-filling as the caps).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshDemand {
    pub vertices: u64,
    pub importance: f64,
    pub floor: u64,
}

/// How budgets follow importance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BudgetRule {
    /// `K_M ∝ B(M)^a V_M^(1-a)` (module docs; `a = 1` is the paper's text).
    #[default]
    Blend,
    /// The authors' code (ALGORITHM.md section 6): the fraction of its vertices a mesh keeps is
    /// proportional to `B(M)`, so `K_M ∝ B(M) V_M`, clamped at `V_M` and renormalised (the water-filling).
    Fraction,
}

impl BudgetRule {
    /// Whether this is the default rule (records leave it out).
    pub fn is_blend(&self) -> bool {
        *self == BudgetRule::Blend
    }
}

/// Options of the split.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BudgetOptions {
    /// No mesh gets fewer vertices than this (or than it has), `min_vertices` in ALGORITHM.md (4).
    pub min_vertices: u64,
    /// Meshes with no importance to speak of get no vertices at all (they are dropped from the output):
    /// those whose `B(M)` is at most [`CULL_BELOW`] of the scene's.
    pub cull_invisible: bool,
    /// `a` of `K_M ∝ B(M)^a V_M^(1-a)` (module docs): 1 = the paper, 0 = uniform reduction.
    pub exponent: f64,
    /// Which rule (the exponent is [`BudgetRule::Blend`]'s).
    pub rule: BudgetRule,
}

/// `--cull-invisible` culls a mesh whose budget importance is at most this fraction of the scene's sum.
/// Not exactly zero: a mesh behind the camera that catches a few bounced paths would be culled with one
/// seed and kept with another; a ten-thousandth of the scene's importance is far below what any mesh
/// the image shows has (a mesh covering one pixel of an 800 x 600 image has two millionths of its view
/// importance but its irradiance and shadow terms besides), and above that noise.
pub const CULL_BELOW: f64 = 1e-4;

/// The default budget exponent (module docs).
pub const DEFAULT_BUDGET_EXPONENT: f64 = 0.25;

/// The paper's budget exponent: `K_M ∝ B(M)`.
pub const PAPER_BUDGET_EXPONENT: f64 = 1.0;

/// [`PAPER_BUDGET_EXPONENT`], for records written before the exponent existed (a serde default).
pub fn paper_exponent() -> f64 {
    PAPER_BUDGET_EXPONENT
}

impl Default for BudgetOptions {
    fn default() -> Self {
        BudgetOptions {
            min_vertices: 4,
            cull_invisible: false,
            exponent: DEFAULT_BUDGET_EXPONENT,
            rule: BudgetRule::Blend,
        }
    }
}

/// The split.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Budgets {
    /// Vertex budget per mesh, in input order; 0 means culled.
    pub targets: Vec<u64>,
    /// The target asked for.
    pub requested: u64,
    /// What the budgets add up to: equal to `requested` unless caps or floors forbid it.
    pub total: u64,
    /// Why the total differs from the target, when it does.
    pub note: Option<String>,
    /// Per mesh: whether its budget is its own floor ([`MeshDemand::floor`], above `min_vertices`),
    /// i.e. it cannot give up what its share would have taken.
    pub at_floor: Vec<bool>,
}

/// The weight a mesh's share is proportional to: `B^a V^(1-a)`, of `B` and `V` as fractions of their sums
/// over the visible meshes (so the powers do not depend on the units of `B`); 0 for invisible meshes. The
/// split is in proportion to these (before caps and floors), and so is what
/// [`crate::importance::stable`] compares between the halves of a gathering.
pub fn demand_weights(meshes: &[MeshDemand], exponent: f64, rule: BudgetRule) -> Vec<f64> {
    let visible = |m: &MeshDemand| m.importance.is_finite() && m.importance > 0.0;
    let sum_b: f64 = meshes.iter().filter(|m| visible(m)).map(|m| m.importance).sum();
    let sum_v: f64 = meshes.iter().filter(|m| visible(m)).map(|m| m.vertices as f64).sum();
    let a = if exponent.is_finite() {
        exponent.clamp(0.0, 1.0)
    } else {
        PAPER_BUDGET_EXPONENT
    };
    meshes
        .iter()
        .map(|m| {
            if !visible(m) || sum_b <= 0.0 || !sum_b.is_finite() {
                0.0
            } else if rule == BudgetRule::Fraction {
                (m.importance / sum_b) * (m.vertices as f64 / sum_v.max(1.0))
            } else if a == 1.0 {
                m.importance
            } else {
                (m.importance / sum_b).powf(a) * (m.vertices as f64 / sum_v.max(1.0)).powf(1.0 - a)
            }
        })
        .collect()
}

/// Split `target` vertices over `meshes` by importance.
pub fn split(meshes: &[MeshDemand], target: u64, opts: &BudgetOptions) -> Budgets {
    let n = meshes.len();
    // Culling: a mesh at or below CULL_BELOW of the scene's importance counts as invisible.
    let culled: Vec<MeshDemand>;
    let meshes = if opts.cull_invisible {
        let sum: f64 = meshes
            .iter()
            .filter(|m| m.importance.is_finite() && m.importance > 0.0)
            .map(|m| m.importance)
            .sum();
        culled = meshes
            .iter()
            .map(|m| MeshDemand {
                importance: if m.importance > CULL_BELOW * sum {
                    m.importance
                } else {
                    0.0
                },
                ..*m
            })
            .collect();
        &culled[..]
    } else {
        meshes
    };
    let w = demand_weights(meshes, opts.exponent, opts.rule);
    let mut targets = vec![0u64; n];
    let mut fixed = vec![false; n];
    let mut at_floor = vec![false; n];
    let floor = |m: &MeshDemand| opts.min_vertices.max(m.floor).min(m.vertices);
    // What cannot take part in the proportional split: invisible meshes (floor or culled).
    let mut left = target as f64;
    for (i, m) in meshes.iter().enumerate() {
        if w[i] <= 0.0 || !w[i].is_finite() {
            fixed[i] = true;
            targets[i] = if opts.cull_invisible { 0 } else { floor(m) };
            at_floor[i] = !opts.cull_invisible && m.floor > opts.min_vertices;
            left -= targets[i] as f64;
        }
    }
    // Water-filling: give shares in proportion to importance; a mesh whose share passes its vertex count
    // is capped there, one whose share is under the floor is raised to it, and the rest is split again
    // among the others, until no share moves.
    let mut shares = vec![0f64; n];
    loop {
        let sum_b: f64 = (0..n).filter(|&i| !fixed[i]).map(|i| w[i]).sum();
        if sum_b <= 0.0 {
            break;
        }
        let mut changed = false;
        for i in (0..n).filter(|&i| !fixed[i]) {
            shares[i] = left.max(0.0) * w[i] / sum_b;
        }
        // Caps first: capped vertices free budget for everyone else.
        for i in 0..n {
            if !fixed[i] && shares[i] >= meshes[i].vertices as f64 {
                fixed[i] = true;
                targets[i] = meshes[i].vertices;
                left -= targets[i] as f64;
                changed = true;
            }
        }
        if changed {
            continue;
        }
        for i in 0..n {
            if !fixed[i] && shares[i] < floor(&meshes[i]) as f64 {
                fixed[i] = true;
                at_floor[i] = meshes[i].floor > opts.min_vertices;
                targets[i] = floor(&meshes[i]);
                left -= targets[i] as f64;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    // Largest-remainder rounding of the free shares, so that they sum to what is left.
    let free: Vec<usize> = (0..n).filter(|&i| !fixed[i]).collect();
    let left_int = left.max(0.0).round() as u64;
    let mut given = 0u64;
    for &i in &free {
        targets[i] = shares[i].floor() as u64;
        given += targets[i];
    }
    let mut order = free.clone();
    order.sort_by(|&a, &b| {
        let fa = shares[a] - shares[a].floor();
        let fb = shares[b] - shares[b].floor();
        fb.total_cmp(&fa).then(a.cmp(&b))
    });
    for &i in order.iter().take(left_int.saturating_sub(given) as usize) {
        if targets[i] < meshes[i].vertices {
            targets[i] += 1;
        }
    }
    let total: u64 = targets.iter().sum();
    let note = (total != target).then(|| {
        if total > target {
            format!(
                "the floors (at least {} vertices per mesh, and what meshes that cannot be reduced further \
                 keep) need {total} vertices, more than the target {target}",
                opts.min_vertices
            )
        } else {
            format!("every mesh is at its full vertex count: {total} vertices, less than the target {target}")
        }
    });
    Budgets {
        targets,
        requested: target,
        total,
        note,
        at_floor,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(vertices: u64, importance: f64) -> MeshDemand {
        MeshDemand {
            vertices,
            importance,
            floor: 0,
        }
    }

    fn paper() -> BudgetOptions {
        BudgetOptions {
            exponent: PAPER_BUDGET_EXPONENT,
            ..Default::default()
        }
    }

    /// Issue 13: a mesh that cannot be reduced below its floor gets the floor, says so, and the others
    /// share what it could not give up, so the scene still meets its target.
    #[test]
    fn a_mesh_at_its_floor_is_paid_for_by_the_others() {
        let stuck = MeshDemand {
            floor: 300,
            ..d(1000, 1.0)
        };
        let b = split(&[stuck, d(1000, 1.0), d(1000, 2.0)], 600, &paper());
        // Without the floor: 150, 150, 300. With it: 300, and 300 split 1 : 2.
        assert_eq!(b.targets, vec![300, 100, 200]);
        assert_eq!(b.at_floor, vec![true, false, false]);
        assert_eq!(b.total, 600);
        // A floor below the share changes nothing and is not reported.
        let low = MeshDemand {
            floor: 100,
            ..d(1000, 1.0)
        };
        let b = split(&[low, d(1000, 1.0), d(1000, 2.0)], 600, &paper());
        assert_eq!(b.targets, vec![150, 150, 300]);
        assert_eq!(b.at_floor, vec![false; 3]);
        // Floors that need more than the target: every mesh at its floor, and a note.
        let b = split(
            &[
                stuck,
                MeshDemand {
                    floor: 400,
                    ..d(1000, 1.0)
                },
            ],
            600,
            &paper(),
        );
        assert_eq!(b.targets, vec![300, 400]);
        assert!(b.note.is_some_and(|n| n.contains("floors")));
    }

    #[test]
    fn shares_follow_importance_and_sum_to_the_target() {
        let b = split(&[d(1000, 1.0), d(1000, 3.0)], 400, &paper());
        assert_eq!(b.targets, vec![100, 300]);
        assert_eq!(b.total, 400);
        assert!(b.note.is_none());
    }

    #[test]
    fn the_exponent_blends_importance_with_vertex_counts() {
        // a = 0.5: shares as sqrt(B V), 1 : sqrt(3) for equal V, so 400 / (1 + sqrt 3) = 146.4 and 253.6.
        let half = BudgetOptions {
            exponent: 0.5,
            ..Default::default()
        };
        let b = split(&[d(1000, 1.0), d(1000, 3.0)], 400, &half);
        assert_eq!(b.targets, vec![146, 254]);
        // The default a = 0.25: 1 : 3^0.25 = 1.316, so 400 / 2.316 = 172.7 and 227.3.
        let b = split(&[d(1000, 1.0), d(1000, 3.0)], 400, &BudgetOptions::default());
        assert_eq!(b.targets, vec![173, 227]);
        // Importance in proportion to the vertex counts: sqrt(1 * 1000) : sqrt(4 * 4000) = 1 : 4, the
        // uniform reduction, as for any a.
        let b = split(&[d(1000, 1.0), d(4000, 4.0)], 500, &BudgetOptions::default());
        assert_eq!(b.targets, vec![100, 400]);
        // a = 0: the vertex counts alone (importance only decides who is visible).
        let uniform = BudgetOptions {
            exponent: 0.0,
            ..Default::default()
        };
        let b = split(&[d(1000, 1.0), d(3000, 100.0), d(500, 0.0)], 404, &uniform);
        assert_eq!(b.targets, vec![100, 300, 4]);
        // Out of range or not a number: clamped, or the paper's rule.
        let b = split(
            &[d(1000, 1.0), d(1000, 3.0)],
            400,
            &BudgetOptions {
                exponent: 7.0,
                ..paper()
            },
        );
        assert_eq!(b.targets, vec![100, 300]);
        let b = split(
            &[d(1000, 1.0), d(1000, 3.0)],
            400,
            &BudgetOptions {
                exponent: f64::NAN,
                ..paper()
            },
        );
        assert_eq!(b.targets, vec![100, 300]);
    }

    #[test]
    fn the_fraction_rule_keeps_fractions_in_proportion_to_importance() {
        // K_M ~ B V: 0.75 * 1000 : 0.25 * 100 = 30 : 1 of 550, 532.26 and 17.74, rounded by largest
        // remainder; the fractions kept, 0.532 and 0.18, are about 3 : 1 as the importances are.
        let fraction = BudgetOptions {
            rule: BudgetRule::Fraction,
            ..Default::default()
        };
        let b = split(&[d(1000, 0.75), d(100, 0.25)], 550, &fraction);
        assert_eq!(b.targets, vec![532, 18]);
        // A mesh whose share would pass its own count is capped, and the rest goes to the other.
        let b = split(&[d(1000, 1.0), d(100, 100.0)], 550, &fraction);
        assert_eq!(b.targets, vec![450, 100]);
        // The exponent does not matter under this rule.
        let b2 = split(
            &[d(1000, 1.0), d(100, 100.0)],
            550,
            &BudgetOptions {
                exponent: 0.0,
                ..fraction
            },
        );
        assert_eq!(b.targets, b2.targets);
    }

    #[test]
    fn a_capped_mesh_gives_its_surplus_to_the_others() {
        // The tiny, important mesh would get 900 of 1000 but has only 50 vertices.
        let b = split(&[d(50, 9.0), d(10_000, 1.0)], 1000, &paper());
        assert_eq!(b.targets, vec![50, 950]);
    }

    #[test]
    fn invisible_meshes_get_the_floor_or_are_culled() {
        let meshes = [d(1000, 0.0), d(1000, 1.0), d(2, 0.0)];
        let b = split(&meshes, 500, &BudgetOptions::default());
        assert_eq!(b.targets, vec![4, 494, 2]);
        assert_eq!(b.total, 500);
        let b = split(
            &meshes,
            500,
            &BudgetOptions {
                cull_invisible: true,
                ..Default::default()
            },
        );
        assert_eq!(b.targets, vec![0, 500, 0]);
        // Culling is relative: at most CULL_BELOW of the scene's importance is culled, above it kept.
        let faint = [d(1000, 1.0), d(1000, 0.9 * CULL_BELOW), d(1000, 2.0 * CULL_BELOW)];
        let b = split(
            &faint,
            500,
            &BudgetOptions {
                cull_invisible: true,
                ..Default::default()
            },
        );
        assert_eq!(b.targets[1], 0);
        assert!(b.targets[2] > 0, "{:?}", b.targets);
        // Without culling the faint mesh is budgeted as before.
        assert!(split(&faint, 500, &BudgetOptions::default()).targets[1] > 0);
        // An invisible mesh that cannot go below its floor keeps it, and says so (unless culled).
        let stuck = MeshDemand {
            floor: 300,
            ..d(1000, 0.0)
        };
        let b = split(&[stuck, d(1000, 1.0)], 500, &BudgetOptions::default());
        assert_eq!((b.targets, b.at_floor), (vec![300, 200], vec![true, false]));
        let culled = BudgetOptions {
            cull_invisible: true,
            ..Default::default()
        };
        let b = split(&[stuck, d(1000, 1.0)], 500, &culled);
        assert_eq!((b.targets, b.at_floor), (vec![0, 500], vec![false, false]));
    }

    #[test]
    fn a_share_below_the_floor_is_raised_and_the_rest_rebalanced() {
        let b = split(&[d(1000, 1e-6), d(1000, 1.0)], 100, &paper());
        assert_eq!(b.targets, vec![4, 96]);
    }

    #[test]
    fn impossible_targets_are_said() {
        let b = split(&[d(10, 1.0), d(10, 1.0)], 100, &BudgetOptions::default());
        assert_eq!(b.targets, vec![10, 10]);
        assert!(b.note.as_deref().unwrap().contains("full vertex count"));
        let b = split(&[d(100, 1.0), d(100, 1.0), d(100, 1.0)], 6, &BudgetOptions::default());
        assert_eq!(b.targets, vec![4, 4, 4]);
        assert!(b.note.as_deref().unwrap().contains("floor"));
    }

    #[test]
    fn random_splits_respect_caps_floors_and_the_sum() {
        let mut s = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for _ in 0..500 {
            let n = 1 + next() % 12;
            let meshes: Vec<_> = (0..n)
                .map(|_| {
                    d(
                        5 + next() % 5000,
                        if next() % 5 == 0 {
                            0.0
                        } else {
                            (next() % 1000) as f64 / 7.0
                        },
                    )
                })
                .collect();
            let sum_v: u64 = meshes.iter().map(|m| m.vertices).sum();
            let target = next() % (sum_v + 1);
            let opts = BudgetOptions {
                exponent: [0.0, 0.5, 1.0][(next() % 3) as usize],
                ..Default::default()
            };
            let b = split(&meshes, target, &opts);
            for (m, &t) in meshes.iter().zip(&b.targets) {
                assert!(t <= m.vertices, "cap");
                assert!(t >= 4.min(m.vertices), "floor");
            }
            let floors: u64 = meshes.iter().map(|m| 4.min(m.vertices)).sum();
            // The most the budgets can reach: every visible mesh whole, every invisible one at the floor.
            let most: u64 = meshes
                .iter()
                .map(|m| {
                    if m.importance > 0.0 {
                        m.vertices
                    } else {
                        4.min(m.vertices)
                    }
                })
                .sum();
            if (floors..=most).contains(&target) && meshes.iter().any(|m| m.importance > 0.0) {
                assert_eq!(b.total, target, "{meshes:?} {target} {:?}", b.targets);
            }
        }
    }
}
