"""Config loading, overrides and their validation errors."""
import pytest

from geomap.engine.config import NoiseConfig, TrainConfig, load_config, parse_override


class TestParseOverride:
    def test_values_are_yaml(self):
        assert parse_override("train.lr=3e-4") == ("train.lr", 3e-4)
        assert parse_override("train.steps=12") == ("train.steps", 12)
        assert parse_override("train.amp=false") == ("train.amp", False)
        assert parse_override("data.input_size=[64, 32]") == ("data.input_size", [64, 32])
        assert parse_override("name=abc") == ("name", "abc")
        assert parse_override("data.av2_log=null") == ("data.av2_log", None)

    @pytest.mark.parametrize("bad", ["train.lr", "=3", "train..lr=1", ".lr=1"])
    def test_exception(self, bad):
        with pytest.raises(ValueError, match="--set"):
            parse_override(bad)


class TestTrainConfig:
    def test_defaults_and_overrides(self):
        cfg = TrainConfig.from_dict({"train": {"steps": 7}, "data": {"noise": {"dropout": 0.5}}},
                                    ["train.lr=1e-3", "data.input_size=[64, 32]", "recipe.name=maptr"])
        assert cfg.train.steps == 7 and cfg.train.lr == 1e-3 and cfg.recipe.name == "maptr"
        assert cfg.data.input_size == (64, 32) and isinstance(cfg.data.noise, NoiseConfig)
        assert cfg.data.noise.dropout == 0.5 and cfg.data.noise.jitter_m == NoiseConfig().jitter_m
        assert cfg.canvas().size == (64, 32)

    def test_round_trip(self):
        cfg = TrainConfig.from_dict({}, ["train.steps=3", "data.x_range=[-10, 10]"])
        again = TrainConfig.from_dict(cfg.to_dict())
        assert again == cfg
        assert again.data.x_range == (-10.0, 10.0)

    def test_int_promoted_to_float_not_reverse(self):
        assert TrainConfig.from_dict({}, ["train.lr=1"]).train.lr == 1.0
        with pytest.raises(TypeError, match=r"train.steps: Value '1.5' of type 'float' could not be converted to Int"):
            TrainConfig.from_dict({}, ["train.steps=1.5"])

    def test_yaml_floats_and_legacy_recipe_key(self, tmp_path):
        p = tmp_path / "c.yaml"
        p.write_text("train:\n  lr: 3e-4\n  recipe: maptr\n")  # YAML 1.1 reads 3e-4 as a string
        cfg = load_config(p)
        assert cfg.train.lr == 3e-4 and cfg.recipe.name == "maptr"
        assert TrainConfig.from_dict({}, ["train.recipe=maptr"]).recipe.name == "maptr"
        with pytest.raises(ValueError, match="train.recipe: 'maptr' contradicts recipe.name='mapvr'"):
            TrainConfig.from_dict({"train": {"recipe": "maptr"}, "recipe": {"name": "mapvr"}})

    @pytest.mark.parametrize("override, exc, msg", [
        ("train.stepz=3", ValueError, r"train.stepz: unknown key; valid keys of 'train': \[.*'steps'"),
        ("trian.steps=3", ValueError, r"trian: unknown key; valid keys of 'config'"),
        ("train.steps=many", TypeError, r"train.steps: Value 'many' of type 'str' could not be converted to Integer"),
        ("train.amp=maybe", TypeError, r"train.amp: Value 'maybe' is not a valid bool"),
        ("recipe.name=detr", ValueError, r"recipe.name: Invalid value 'detr', expected one of \['maptr', 'mapvr'\]"),
        ("train.recipe=detr", ValueError, r"recipe.name: Invalid value 'detr'"),
        ("recipe.line_grad=approx", ValueError, r"recipe.line_grad: Invalid value 'approx', expected one of "
                                                r"\['exact', 'public'\]"),
        ("recipe.dice_weight=-1", ValueError, r"recipe.dice_weight: expected a finite number >= 0, got -1.0"),
        ("recipe.dice_wieght=1", ValueError, r"recipe.dice_wieght: unknown key; valid keys of 'recipe': \['name'"),
        ("recipe.loss_render_size=[64]", TypeError, r"recipe.loss_render_size: TupleConfig length 1"),
        ("data.input_size=[64]", TypeError, r"data.input_size: TupleConfig length 1 does not match type hint length 2"),
        ("data.input_size=[64, x]", TypeError, r"data.input_size: an element of \[64, 'x'\] could not be converted"),
        ("data.perm_pattern=v1", ValueError, r"data.perm_pattern: Invalid value 'v1'"),
        ("train.steps=0", ValueError, r"train.steps: expected an integer > 0, got 0"),
        ("train.lr=-1", ValueError, r"train.lr: expected a value > 0, got -1"),
        ("data.noise.dropout=1.5", ValueError, r"data.noise.dropout: expected a value in \[0, 1\], got 1.5"),
        ("data.noise.blur_px=-1", ValueError, r"data.noise.blur_px: expected a value >= 0"),
        ("eval.metrics=[iou]", ValueError, r"eval.metrics\[0\]: Invalid value 'iou'"),
        ("eval.metrics=[]", ValueError, r"eval.metrics: expected a non-empty list"),
        ("data.source=av2", ValueError, r"data.av2_log: required"),
        ("data.source=json", ValueError, r"data.train_json: required when data.source is 'json'"),
        ("data.val_source=json", ValueError, r"data.val_json: required when data.val_source is 'json'"),
        ("data.source=kitti", ValueError, r"data.source: Invalid value 'kitti', expected one of "
                                          r"\['synthetic', 'av2', 'json', 'nuscenes'"),
        ("data.source=nuscenes", ValueError, r"data.dataroot: required"),
        ("device=tpu", ValueError, r"device: expected 'auto', 'cpu' or 'cuda"),
        ("data.x_range=[5, -5]", ValueError, r"data.x_range: expected \(min, max\) with min < max"),
        ("train.steps.x=1", TypeError, r"train.steps: Value .* of type 'DictConfig' could not be converted"),
        ("model.preset=huge", ValueError, r"model.preset: Invalid value 'huge', expected one of \['tiny', 'maptr_tiny'\]"),
    ])
    def test_exception(self, override, exc, msg):
        with pytest.raises(exc, match=msg):
            TrainConfig.from_dict({}, [override])

    def test_section_must_be_mapping(self):
        with pytest.raises(TypeError, match="train: Merge error: int is not a subclass of TrainSection"):
            TrainConfig.from_dict({"train": 3})
        with pytest.raises(TypeError, match="config: expected a mapping at the top level"):
            TrainConfig.from_dict([1, 2])


class TestLoadConfig:
    def test_shipped_configs_load(self):
        from pathlib import Path

        root = Path(__file__).resolve().parents[2] / "configs"
        names = sorted(p.stem for p in root.glob("*.yaml"))
        assert {"quick_cpu", "baseline_cpu", "maptr_tiny_gpu"} <= set(names)
        for name in names:
            cfg = load_config(root / f"{name}.yaml")
            assert cfg.name == name

    def test_exception(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="config: no such file"):
            load_config(tmp_path / "nope.yaml")
        bad = tmp_path / "bad.yaml"
        bad.write_text("train: [1, 2\n")
        with pytest.raises(ValueError, match="invalid YAML"):
            load_config(bad)
        p = tmp_path / "c.yaml"
        p.write_text("train:\n  steps: 4\n")
        assert load_config(p, ["train.steps=9"]).train.steps == 9


class TestModelSection:
    def test_overrides_typed_by_preset(self):
        from geomap.model import ModelConfig

        cfg = TrainConfig.from_dict({"model": {"preset": "tiny", "embed_dims": 32}}, ["model.num_queries=10"])
        m = cfg.model_config()
        assert isinstance(m, ModelConfig)
        assert m.embed_dims == 32 and m.num_queries == 10 and m.input == "bev"
        assert TrainConfig.from_dict({}, ["data.input=camera"]).model_config().input == "camera"
        assert TrainConfig.from_dict({}, ["data.x_range=[-10, 10]"]).model_config().x_range == (-10.0, 10.0)

    @pytest.mark.parametrize("override, exc, msg", [
        ("model.embed_dimz=3", ValueError, r"model.embed_dimz: unknown key; valid keys of 'model'"),
        ("model.embed_dims=wide", TypeError, r"model.embed_dims: Value 'wide' of type 'str' could not be converted"),
        ("model.embed_dims=30", ValueError, r"model.embed_dims: expected a multiple of num_heads=4, got 30"),
        ("model.input=camera", ValueError, r"model.input: not a model key; it follows data.input"),
        ("model.x_range=[-1, 1]", ValueError, r"model.x_range: not a model key; it follows data.x_range"),
    ])
    def test_exception(self, override, exc, msg):
        with pytest.raises(exc, match=msg):  # raised when the config is built, not later
            TrainConfig.from_dict({}, [override])


class TestClasses:
    def test_extended_table_sets_num_classes(self):
        cfg = TrainConfig.from_dict({"classes": {0: ["divider", "line"], 1: ["ped_crossing", "polygon"],
                                                 2: ["boundary", "line"], 3: ["stop_line", "line"]}})
        assert cfg.class_table().name(3) == "stop_line"
        assert cfg.model_config().num_classes == 4
        assert TrainConfig.from_dict(cfg.to_dict()).class_table() == cfg.class_table()
        assert TrainConfig.from_dict({}).model_config().num_classes == 3

    def test_exception(self):
        with pytest.raises(ValueError, match="classes: entries\\[0\\]: geometry must be 'line' or 'polygon'"):
            TrainConfig.from_dict({"classes": {0: ["divider", "curve"]}})
        with pytest.raises(ValueError, match="model.num_classes: not a model key; it follows classes"):
            TrainConfig.from_dict({}, ["model.num_classes=5"])


class TestRecipeSection:
    def test_named_recipe_with_overrides(self):
        from geomap.model import get_recipe

        assert TrainConfig.from_dict({}).make_recipe() == get_recipe("mapvr")
        cfg = TrainConfig.from_dict({"recipe": {"name": "maptr", "dice_weight": 3}},
                                    ["recipe.line_grad=public", "recipe.loss_render_size=[64, 32]"])
        assert cfg.make_recipe() == get_recipe("maptr", dice_weight=3.0, line_grad="public",
                                               loss_render_size=(64, 32))
        assert TrainConfig.from_dict(cfg.to_dict()) == cfg
        assert cfg.to_dict()["recipe"] == {"name": "maptr", "dice_weight": 3.0, "line_grad": "public",
                                           "loss_render_size": [64, 32]}

    def test_override_reaches_criterion_and_matcher(self, tmp_path):
        from geomap.engine.stream import collate_train
        from geomap.engine.train import Trainer

        over = ["device=cpu", f"out_dir={tmp_path}", "data.train_frames=2", "data.val_frames=1", "recipe.name=maptr",
                "recipe.line_grad=public", "recipe.gt_render=fixed", "recipe.dice_weight=2",
                "recipe.match_dice_weight=7", "data.perm_pattern=v3"]
        tr = Trainer(TrainConfig.from_dict({}, over), progress=False)
        for r in (tr.criterion.recipe, tr.criterion.matcher.recipe):  # maptr's are exact, dense, 0, 0
            assert (r.name, r.line_grad, r.gt_render, r.dice_weight, r.match_dice_weight) == \
                ("maptr", "public", "fixed", 2.0, 7.0)
        assert tr.train_set.dataset.perm_pattern == "v3"
        # and the renderer is called with it, in the loss and in the matching cost
        calls = []
        real = tr.criterion.renderer

        def spy(*a, **kw):
            calls.append(kw.get("line_grad", "exact"))
            return real(*a, **kw)

        tr.criterion.renderer = tr.criterion.matcher.renderer = spy
        inputs, targets = collate_train([tr.train_set[(0, 0)]])
        tr.train_step(inputs, targets)
        assert calls and set(calls) == {"public"}
