from benchmarl_gaingain.models.attention_gain import AttentionGain, AttentionGainConfig

__all__ = ["AttentionGain", "AttentionGainConfig"]
