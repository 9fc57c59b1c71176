"""Data-parallel training on 2 CPU processes (gloo), as torchrun runs it: identical weights on every rank, different
samples per rank, rank-0 checkpoints that every rank resumes from."""

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _live_weights(tr):
    return {k: v.clone() for k, v in tr.last_model.state_dict().items()}


def _worker(rank, world, port, data, out, mode, result_dir):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from unwarp.train import Trainer, config_by_name, init_distributed, load_checkpoint

    info, device = init_distributed("cpu")
    cfg = config_by_name("smoke", steps={"texture": 8, "image": 2, "mapper": 2, "finetune": 2}, lr=3e-3)
    tr = Trainer(cfg, "tshirt", data, out, device=device, progress=False, dist=info)
    first = tr.synth.batch(cfg.batch, 0, seed=tr.batch_seed("texture"))
    if mode == "interrupted":
        tr.cfg.ckpt_every_s = 0.0
        tr.run_stage("texture", max_seconds=0.0)  # one step, checkpointed by rank 0, then "killed"
        tr.cfg.ckpt_every_s = cfg.ckpt_every_s
    tr.run(["texture"])
    state = load_checkpoint(tr.ckpt_path("texture"))["model"]  # the finished checkpoint, as every rank reads it
    assert not any(torch.equal(state[k], v) for k, v in tr._model_for("texture").state_dict().items()
                   if k.startswith("texture_ae.") and v.numel() > 100)  # trained, not the initialization
    torch.save({"state": state, "live": _live_weights(tr), "views": first.view_idx,
                "texture": first.texture[:, :, ::8, ::8]}, os.path.join(result_dir, f"{mode}_{rank}.pt"))
    dist.destroy_process_group()


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    res = root / "results"
    res.mkdir()
    for mode in ("full", "interrupted"):
        mp.spawn(_worker, args=(2, _free_port(), str(tiny_dataset), str(root / mode), mode, str(res)), nprocs=2,
                 join=True)
    return root, res


def test_ranks_hold_identical_weights_and_saw_different_samples(runs):
    root, res = runs
    a, b = torch.load(res / "full_0.pt"), torch.load(res / "full_1.pt")
    # the weights each rank trained in memory (rank 1 never writes a checkpoint) are the same on both ranks
    assert all(torch.equal(a["live"][k], b["live"][k]) for k in a["live"])
    assert all(torch.equal(a["state"][k], a["live"][k]) for k in a["live"])
    assert not torch.equal(a["texture"], b["texture"])  # each rank drew its own textures (and views)
    from unwarp.train import load_checkpoint

    ck = load_checkpoint(root / "full" / "texture.pt")
    assert ck["ranks"] == 2 and ck["step"] == 8
    log = (root / "full" / "log.jsonl").read_text().strip().splitlines()
    assert len(log) == 1  # rank 0 logs alone


def test_a_killed_run_resumes_to_the_same_weights(runs):
    _, res = runs
    a, b = torch.load(res / "full_0.pt"), torch.load(res / "interrupted_1.pt")
    assert all(torch.equal(a["live"][k], b["live"][k]) for k in a["live"])


def test_two_ranks_differ_from_one(runs, tiny_dataset, tmp_path):
    """Two ranks average two different batches a step: not the single-process run (whose stream is rank 0's)."""
    from unwarp.train import Trainer, config_by_name

    _, res = runs
    cfg = config_by_name("smoke", steps={"texture": 8, "image": 2, "mapper": 2, "finetune": 2}, lr=3e-3)
    tr = Trainer(cfg, "tshirt", tiny_dataset, tmp_path / "one", progress=False)
    first = tr.synth.batch(cfg.batch, 0, seed=tr.batch_seed("texture"))
    assert torch.equal(first.texture[:, :, ::8, ::8], torch.load(res / "full_0.pt")["texture"])
    tr.run(["texture"])
    from unwarp.train import load_checkpoint

    one = load_checkpoint(tr.ckpt_path("texture"))["model"]
    two = torch.load(res / "full_0.pt")["state"]
    assert not all(torch.equal(one[k], two[k]) for k in one)


def _dense_worker(rank, world, port, data, out, result_dir):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    import torch.distributed as dist

    from unwarp.train import init_distributed
    from unwarp.train_dense import DenseTrainer, config_by_name

    info, device = init_distributed("cpu")
    tr = DenseTrainer(config_by_name("smoke"), "tshirt", data, out, device=device, progress=False, dist=info)
    first = tr.synth.dense_batch(2, 0, tr.lut, seed=tr.cfg.seed * 1000 + 1 + 7919 * info.rank)
    tr.run()
    dist.barrier()
    ck = torch.load(tr.ckpt_path("corr"), weights_only=False)
    torch.save({"ranks": ck["ranks"], "views": first.view_idx, "image": first.image[:, :, ::8, ::8]},
               os.path.join(result_dir, f"dense_{rank}.pt"))
    dist.destroy_process_group()


def test_dense_training_runs_data_parallel(tiny_dataset, tmp_path):
    # the dense recipe under 2 ranks (DDP, gloo): each rank draws its own pairs, rank 0 writes the checkpoints
    res = tmp_path / "res"
    res.mkdir()
    mp.spawn(_dense_worker, args=(2, _free_port(), str(tiny_dataset), str(tmp_path / "run"), str(res)), nprocs=2,
             join=True)
    a, b = (torch.load(res / f"dense_{r}.pt", weights_only=False) for r in (0, 1))
    assert a["ranks"] == b["ranks"] == 2
    assert not torch.equal(a["image"], b["image"])
    assert (tmp_path / "run" / "completion.pt").is_file()
