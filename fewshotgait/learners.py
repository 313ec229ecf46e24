"""Where fewshotgait.learners went: importing it says so in one line."""
raise ImportError("fewshotgait.learners was regrouped into fewshotgait.training: ANIL, Meta-SGD and LSLR meta-train"
                  " through fewshotgait.training.meta (meta_train, head_names), Reptile is fewshotgait.training.reptile,"
                  " learned step sizes fine-tune with fewshotgait.training.finetune_learned; import from"
                  " fewshotgait.training")
