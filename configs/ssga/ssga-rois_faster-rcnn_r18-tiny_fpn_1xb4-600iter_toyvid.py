# The toy SSGA whose stages read RoIs of the neighbour's feature maps (the study's RoI
# ablations start here): stage i embeds, with the base's own frozen box head, the neighbour's
# base box that overlaps the current box best (the enlarged glimpse where none reaches IoU
# 0.5). The shipped toy config reads the same embeddings of those boxes, computed once per
# frame instead of once per stage (`local_features='neighbour_embeds'`).
_base_ = ['./ssga_faster-rcnn_r18-tiny_fpn_1xb4-600iter_toyvid.py']

model = dict(
    # matched against the neighbour's B_0, as the RoI ablations always were (the shipped
    # config's memory of proposals and best B_0 is for the embeddings it keeps)
    adapter=dict(memory_boxes='regressed', reembed_objects=None),
    ssga_head=dict(
        # The base head's embedding (rather than a new grouped conv learnt on the 96 finetune
        # videos alone: on every study dataset that conv's stages grew more confident on val
        # frames where they were no more accurate, stage_diagnostics.py), so the RoI is the
        # one that head reads, 7 x 7 at 64 channels.
        local_features='base_head',
        roi_extractor=dict(
            _delete_=True,  # the shipped config has none
            type='SingleRoIExtractor',
            roi_layer=dict(type='RoIAlign', output_size=7, sampling_ratio=2),
            out_channels=64,
            featmap_strides=[4, 8, 16, 32]),
        glimpse_scales=(3.0, 2.0, 1.5, 1.0)))
