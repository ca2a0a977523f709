"""A hand model cut down to a few vertices, exact for those vertices and the joints.

Optimisers that only look at contact patches and landmarks need not skin the
whole mesh. Joint positions are linear in the shaped template, so they are
carried as 16 extra "joint vertices" whose template and shape basis are the
regressed joints; the reduced regressor picks them out exactly. The result is
an ordinary ``HandModelData``, so ``HandLayer`` / ``FastHand`` run it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsglove_sdk.hand.model_data import NUM_JOINTS, TIP_GROUPS, HandModelData


@dataclass(frozen=True)
class SubModel:
    """A reduced model and where the original vertices went.

    Attributes:
        data: The reduced ``HandModelData`` (selected vertices, then 16 joint vertices).
        vertex_ids: ``(K,)`` original indices of the selected vertices, in reduced order.
        groups: Name → indices into the reduced vertices, for every group of the original model.
    """

    data: HandModelData
    vertex_ids: np.ndarray
    groups: dict[str, np.ndarray]


def sub_model(model: HandModelData, vertex_ids: np.ndarray) -> SubModel:
    """Keep ``vertex_ids`` (plus every tip vertex, so keypoints stay defined) of ``model``.

    Groups are restricted to the kept vertices; a group with none kept maps to an empty array.
    """
    tips = np.concatenate([model.vertex_groups[g] for g in TIP_GROUPS])
    keep = np.unique(np.concatenate([np.asarray(vertex_ids, dtype=np.int64).ravel(), tips]))
    if keep.size and (keep.min() < 0 or keep.max() >= model.num_vertices):
        raise ValueError(f"sub_model: vertex ids must lie in 0..{model.num_vertices - 1}")
    where = np.full(model.num_vertices, -1, dtype=np.int64)
    where[keep] = np.arange(keep.size)
    k = keep.size
    shapedirs_joints = np.einsum("jv,vcs->jcs", model.J_regressor, model.shapedirs)
    regressor = np.zeros((NUM_JOINTS, k + NUM_JOINTS))
    regressor[:, k:] = np.eye(NUM_JOINTS)
    posedirs = None
    if model.posedirs is not None:
        posedirs = np.concatenate([model.posedirs[keep], np.zeros((NUM_JOINTS, 3, model.posedirs.shape[2]))])
    groups = {name: where[idx][where[idx] >= 0] for name, idx in model.vertex_groups.items()}
    data = HandModelData(
        hand=model.hand,
        v_template=np.concatenate([model.v_template[keep], model.J_regressor @ model.v_template]),
        shapedirs=np.concatenate([model.shapedirs[keep], shapedirs_joints]),
        posedirs=posedirs,
        J_regressor=regressor,
        weights=np.concatenate([model.weights[keep], np.eye(NUM_JOINTS)]),
        faces=np.zeros((0, 3), dtype=np.int64),
        parents=model.parents.copy(),
        vertex_groups=groups,
        name=f"{model.name}[sub{k}]",
        source=model.source,
    )
    return SubModel(data, keep, groups)
