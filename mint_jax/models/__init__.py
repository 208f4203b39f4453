"""Model building blocks with released weight layouts: Gemma (mixture-of-experts attention) and PaliGemma
(SigLIP + Gemma prefix, openpi's tree), SigLIP, DINOv2, BERT-family text encoders; and the small encoders
trained from scratch (conv image encoder, byte-level text)."""
