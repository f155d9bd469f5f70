"""VLM pieces made offline, for a machine that cannot reach the Hugging Face hub (this project's CI and CPU checks).

π0 / π0.5 / SmolVLA read their tokenizer (and SmolVLA its whole VLM config and processor) from the hub. Where the hub
cannot be reached, these stand-ins let LeRobot build the policies and run their own pre-processors unchanged:

* :func:`byte_bpe_tokenizer`: a byte-level BPE tokenizer trained on the given texts (every string encodes; no
  unknown token), with the special tokens a VLM expects;
* :func:`tiny_smolvlm`: a SmolVLM folder (config, tokenizer, processor) to pass as SmolVLA's ``vlm_model_name``;
* :func:`hub_cache_tokenizer`: a tokenizer saved into a hub-cache layout under a repo id (e.g. π0's
  ``google/paligemma-3b-pt-224``), so ``from_pretrained(repo_id)`` finds it with ``HF_HUB_OFFLINE=1``.

The policies built this way have random weights and a tokenizer other than their real one: they check that frames,
task strings and processors reach the model, not what a trained VLA does.
"""

from __future__ import annotations

from pathlib import Path

SMOLVLM_SPECIAL = {"fake_image_token": "<fake_token_around_image>", "image_token": "<image>",
                   "global_image_token": "<global-img>", "end_of_utterance_token": "<end_of_utterance>"}


def byte_bpe_tokenizer(texts: list[str], vocab_size: int = 400, extra_special: dict[str, str] | None = None):
    """A ``PreTrainedTokenizerFast``: byte-level BPE learnt from ``texts``, pad / unk / bos / eos plus ``extra_special``
    (attribute name -> token, e.g. SmolVLM's image tokens)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    extra = dict(extra_special or {})
    special = ["<pad>", "<unk>", "<bos>", "<eos>", *extra.values()]
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer, tok.decoder = pre_tokenizers.ByteLevel(add_prefix_space=False), decoders.ByteLevel()
    tok.train_from_iterator(texts, trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=special,
                                                       initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", unk_token="<unk>", bos_token="<bos>",
                                   eos_token="<eos>", extra_special_tokens=extra)


def tiny_smolvlm(out: Path, texts: list[str], image_size: int = 64, text_layers: int = 4) -> Path:
    """A SmolVLM folder for SmolVLA's ``vlm_model_name``: 1 vision layer (patch 16, pixel shuffle 2), ``text_layers``
    Llama layers of width 64, and :func:`byte_bpe_tokenizer` with SmolVLM's image tokens."""
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor, SmolVLMVideoProcessor

    out = Path(out)
    tok = byte_bpe_tokenizer(texts, extra_special=SMOLVLM_SPECIAL)
    SmolVLMProcessor(image_processor=SmolVLMImageProcessor(), tokenizer=tok, video_processor=SmolVLMVideoProcessor(),
                     image_seq_len=4).save_pretrained(out)
    SmolVLMConfig(image_token_id=tok.convert_tokens_to_ids("<image>"), scale_factor=2,
                  vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                                 "num_attention_heads": 2, "image_size": image_size, "patch_size": 16},
                  text_config={"model_type": "llama", "hidden_size": 64, "intermediate_size": 128,
                               "num_hidden_layers": text_layers, "num_attention_heads": 4, "num_key_value_heads": 2,
                               "head_dim": 16, "vocab_size": len(tok), "pad_token_id": 0}).save_pretrained(out)
    return out


def hub_cache_tokenizer(cache: Path, repo_id: str, texts: list[str]) -> Path:
    """Save :func:`byte_bpe_tokenizer` as ``repo_id`` in a hub cache at ``cache`` (point ``HF_HUB_CACHE`` there before
    transformers is imported); returns the snapshot folder."""
    from transformers import PretrainedConfig

    snap = Path(cache) / f"models--{repo_id.replace('/', '--')}" / "snapshots" / "offline"
    byte_bpe_tokenizer(texts).save_pretrained(snap)
    PretrainedConfig().save_pretrained(snap)  # AutoTokenizer reads the repo's config.json too
    (snap.parent.parent / "refs").mkdir(parents=True, exist_ok=True)
    (snap.parent.parent / "refs" / "main").write_text("offline")
    return snap
