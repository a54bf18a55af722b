"""config/paper.yaml: the paper's literal settings load as a preset and give the paper's matcher
(dense graphs over every keypoint, no weight cut, ratio 0.8, d_e = 60, K = 20, pooled matches)."""
from pathlib import Path

import numpy as np

from egoreg_ros.config import LocalizerConfig
from egoreg_ros.matchers import matcher_for_config
from egoreg_ros.matchers.embedding.laplacian import cross_affinity

PAPER = Path(__file__).resolve().parents[1] / "config" / "paper.yaml"

# the paper's statements (Alletto et al., restated in /work/shared/METHOD.md) as LocalizerConfig values
LITERAL = {"retrieval_top_k": 25, "ratio": 0.8, "embedding_ratio": 0.8, "embedding_dim": 60,
           "context_roi_scale": 1.0, "graph_k": 0, "graph_edge_min": 0.0, "graph_keypoints": 0,
           "spatial_weight": 1.0, "window_length": 20, "min_tracked": 0, "keep_untracked": False,
           "verify_min_inliers": 0, "chance_margin": 0.0}


def test_the_paper_preset_loads_and_reproduces_the_literal_settings():
    cfg = LocalizerConfig.from_yaml(PAPER)
    for k, v in LITERAL.items():
        assert getattr(cfg, k) == v, (k, getattr(cfg, k), v)
    assert cfg.window_restart_link_fraction == cfg.window_min_link_fraction     # no window shortening
    # every parameter it does not set keeps the default (the open bandwidths it pins at scale 1)
    default = LocalizerConfig()
    assert all(getattr(cfg, k) == getattr(default, k) for k in default.to_dict()
               if k not in LITERAL and k not in ("window_restart_link_fraction", "spatial_scale",
                                                 "kernel_rule", "kernel_scale", "context_kernel_scale"))
    m = matcher_for_config(LocalizerConfig.from_mapping({**cfg.to_dict(), "method": "sp_temp"}))
    c = m.conf
    assert (c["k_cross"], c["max_query_keypoints"], c["max_db_keypoints"], c["edge_min"]) == (0, 0, 0, 0.0)
    assert (c["ratio"], c["embedding_dim"], c["window_length"], c["min_tracked"]) == (0.8, 60, 20, 0)
    assert m.track_cap == 0                                    # every keypoint is tracked


def test_the_paper_graph_sums_over_all_pairs():
    """With the preset's graph settings the query-database graph has an edge for every pair
    (Eq. 4's sum over all i, j), the default's k-NN graph far fewer."""
    rng = np.random.default_rng(0)
    fq, fd = rng.normal(size=(40, 16)).astype(np.float32), rng.normal(size=(50, 16)).astype(np.float32)
    cfg = LocalizerConfig.from_yaml(PAPER)
    W = cross_affinity(fq, fd, cfg.graph_k, edge_min=cfg.graph_edge_min)
    assert W.nnz == 40 * 50
    d2 = ((fq[:, None] - fd[None]) ** 2).sum(-1)
    s2 = np.median(d2.min(axis=1))
    assert np.allclose(W.toarray(), np.exp(-d2 / s2), rtol=1e-4, atol=1e-12)
    sparse = cross_affinity(fq, fd, LocalizerConfig().graph_k)
    assert sparse.nnz < 40 * 50 / 2


def test_every_params_file_is_keyed_for_any_node_name():
    """Every shipped params file applies under any node name or namespace (issue 10), the paper's
    preset included; and that preset keeps scale 1 for the bandwidths the paper leaves open
    whatever the project's defaults become."""
    import yaml

    from egoreg_ros.config import LocalizerConfig
    for f in sorted(PAPER.parent.glob("*.yaml")):
        data = yaml.safe_load(f.read_text())
        if isinstance(data, dict) and any(isinstance(v, dict) and "ros__parameters" in v for v in data.values()):
            assert list(data) == ["/**"], f
    c = LocalizerConfig.from_yaml(PAPER)
    assert (c.kernel_rule, c.kernel_scale, c.context_kernel_scale) == ("nn", 1.0, 1.0)
