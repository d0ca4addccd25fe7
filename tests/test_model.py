"""The DHC network (docs/design.md §3)."""
import numpy as np
import pytest
import torch

import model as M


def gru(inp, hid):
    return 3 * (inp * hid + hid * hid + 2 * hid)


def test_paper_size_parameter_count():
    C, H, d, heads = 128, 256, 64, 2
    expected = (
        (6 * 9 + 1) * C                      # 3x3 conv 6 -> C
        + 3 * 2 * (C * C * 9 + C)            # three residual blocks of two 3x3 convs
        + (C + 1) * 16                       # 1x1 conv C -> 16
        + gru(16 * 7 * 7, H)                 # GRUCell(784 -> H)
        + 3 * (H + 1) * heads * d            # query, key, value
        + heads * d * d                      # attention output, no bias
        + gru(d, H)                          # the communication GRUCell
        + (H + 1) * 5 + (H + 1)              # dueling heads
    )
    assert M.count_parameters(M.Network(M.PAPER)) == expected == 2_050_582


@pytest.mark.parametrize("cfg", [M.SMALL, M.ModelConfig(channels=8, hidden=16)])
def test_acting_and_sequence_forward_agree(cfg):
    torch.manual_seed(0)
    net = M.Network(cfg).eval()
    T, N = 5, 7
    obs = (torch.rand(T, N, 6, 9, 9) < 0.3).float()
    rng = np.random.default_rng(0)
    comm = torch.from_numpy(np.stack([M.comm_neighbours(rng.integers(0, 6, (N, 2)))
                                      for _ in range(T)]))
    h0 = torch.randn(N, cfg.hidden) * 0.1
    with torch.no_grad():
        q_seq, h_seq = net.sequence(obs, h0, comm)
        h, qs = h0, []
        for t in range(T):
            q, h = net.step(obs[t], h, comm[t])
            qs.append(q)
    torch.testing.assert_close(q_seq, torch.stack(qs), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(h_seq, h, rtol=1e-4, atol=1e-4)


def test_padding_steps_keep_the_hidden_state():
    net = M.Network(M.ModelConfig(channels=8, hidden=16)).eval()
    obs = torch.rand(3, 2, 6, 9, 9)
    valid = torch.tensor([[False, True], [True, True], [False, True]])
    comm = torch.full((3, 2, 2), -1)
    h0 = torch.zeros(2, 16)
    with torch.no_grad():
        _, h = net.sequence(obs, h0, comm, valid)
        _, h_alone = net.step(obs[1, :1], h0[:1], comm[1, :1])
    torch.testing.assert_close(h[:1], h_alone)


def test_agents_without_neighbours_do_not_communicate():
    net = M.Network(M.ModelConfig(channels=8, hidden=16)).eval()
    h = torch.randn(3, 16)
    comm = torch.tensor([[1, -1], [0, -1], [-1, -1]])
    with torch.no_grad():
        out = net.communicate(h, comm)
    torch.testing.assert_close(out[2], h[2])                 # alone: unchanged
    assert not torch.allclose(out[0], h[0])
    # communication only reads the listed agents: changing agent 2 changes nothing for 0, 1
    h2 = h.clone()
    h2[2] += 1
    with torch.no_grad():
        torch.testing.assert_close(net.communicate(h2, comm)[:2], out[:2])


def test_comm_mask_on_hand_made_positions():
    pos = np.array([[0, 0], [0, 1], [2, 2], [4, 4], [0, 5], [9, 9]])
    near = M.comm_neighbours(pos)
    assert near[0].tolist() == [1, 2]          # distances^2: 1 (agent 1), 8 (agent 2), 32 (3)
    assert near[3].tolist() == [2, 4]          # agent 2: 8; agent 4: 17 < agent 1: 25; 0: 32
    assert near[5].tolist() == [-1, -1]        # nobody within Chebyshev 4
    assert near[4].tolist() == [2, 1]          # (2,2): 13 before (0,1): 16
    mask = M.comm_mask(pos)
    assert mask.shape == (6, 6) and not mask.diagonal().any()
    assert mask.sum(1).tolist() == [2, 2, 2, 2, 2, 0]


def test_comm_neighbours_batched_and_ties():
    pos = np.array([[[1, 1], [0, 1], [1, 0], [2, 1]]])   # three at distance 1 from agent 0
    near = M.comm_neighbours(pos)
    assert near.shape == (1, 4, 2) and near[0, 0].tolist() == [1, 2]   # ties by index


def test_precision_is_chosen_at_run_time_not_by_the_file(tmp_path):
    assert M.resolve_precision("float32") == "float32"
    assert M.resolve_precision("bf16") == "bf16"
    assert M.resolve_precision("auto") == ("bf16" if M.native_bf16("cpu") else "float32")
    with pytest.raises(ValueError, match="precision must be one of"):
        M.resolve_precision("fp8")
    # a policy file of the older format says bf16_encoder=True: it is read, not obeyed
    net = M.Network(M.ModelConfig(channels=8, hidden=16))
    state = M.policy_state(net, {}, {})
    state["model_config"]["bf16_encoder"] = True
    torch.save(state, tmp_path / "old.pt")
    loaded, _ = M.load_policy(tmp_path / "old.pt", check_config=lambda c: None,
                              precision="float32")
    assert loaded.precision == "float32" and loaded.config == net.config
    loaded, _ = M.load_policy(tmp_path / "old.pt", check_config=lambda c: None, precision="bf16")
    assert loaded.precision == "bf16"


def test_bf16_encoder_stays_close_to_float32():
    torch.manual_seed(0)
    net = M.Network(M.ModelConfig(channels=8, hidden=16)).eval()
    obs = (torch.rand(20, 6, 9, 9) < 0.3).float()
    with torch.no_grad():
        exact = net.encode(obs)
        rough = net.set_precision("bf16").encode(obs)
    assert rough.dtype == torch.float32
    torch.testing.assert_close(rough, exact, rtol=0.05, atol=0.05)


def test_padding_is_not_encoded_and_changes_nothing_real():
    torch.manual_seed(0)
    net = M.Network(M.ModelConfig(channels=8, hidden=16)).eval()
    obs = (torch.rand(4, 3, 6, 9, 9) < 0.3).float()
    valid = torch.tensor([[True, True, False], [True, True, True],
                          [False, True, True], [False, True, False]])
    comm = torch.full((4, 3, 2), -1)
    h0 = torch.randn(3, 16) * 0.1
    with torch.no_grad():
        q_skip, h_skip = net.sequence(obs, h0, comm, valid)
        latent = net.encode(obs.flatten(0, 1), valid.flatten()).view(4, 3, -1)
    assert (latent[~valid] == 0).all()
    with torch.no_grad():      # the same, encoding every step (padding included)
        full = net.encode(obs.flatten(0, 1)).view(4, 3, -1)
    torch.testing.assert_close(latent[valid], full[valid])
    hidden, qs = h0, []
    with torch.no_grad():
        for t in range(4):
            q, h = net.core(full[t], hidden, comm[t])
            hidden = torch.where(valid[t, :, None], h, hidden)
            qs.append(q)
    torch.testing.assert_close(q_skip[valid], torch.stack(qs)[valid])
    torch.testing.assert_close(h_skip, hidden)


def test_a_sequence_of_no_steps_returns_the_hidden_state():
    net = M.Network(M.ModelConfig(channels=8, hidden=16))
    h0 = torch.randn(3, 16)
    q, h = net.sequence(torch.zeros(0, 3, 6, 9, 9), h0, torch.full((0, 3, 2), -1))
    assert q.shape == (0, 3, 5) and torch.equal(h, h0)
