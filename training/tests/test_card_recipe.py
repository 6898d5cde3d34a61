"""The model card says where the labelling runs started and with which σ (the recipe's `start`
and `sigma`, written by training/default_models.sh)."""

from scancov_train import card


def test_the_card_names_an_odometry_start_and_its_sigma():
    text = card.start_text({"sigma": "0.03,0.03,0.01,0.002,0.002,0.005", "start": "odometry"})
    assert "started from the odometry" in text
    assert "σ = (0.03,0.03,0.01,0.002,0.002,0.005)" in text
    assert "increment" in text


def test_recipes_from_before_start_read_as_the_reference_with_the_papers_sigma():
    text = card.start_text({"sigma": "paper"})
    assert text.startswith("started from the reference pose")
    assert "1, 1, 0.2 m, 5°, 5°, 10°" in text
    assert "odometry" not in text


def test_the_card_names_the_worlds_surface_texture():
    assert "surface texture 0.02 m RMS" in card.texture_text({"surface_roughness": 0.02})
    # recipes from before the knob, and 0, are the exact planes
    assert "exact planes" in card.texture_text({})
    assert "exact planes" in card.texture_text({"surface_roughness": 0})
