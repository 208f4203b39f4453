"""Context encoders: a small conv image encoder trained from scratch, a byte-level text embedding,
and frozen pretrained encoders loaded from their released weight layouts (BERT-family text)."""
