"""mmdet's own shipped configs, shrunk to CPU-test size (ResNet-18, one transformer layer,
few queries/proposals) without changing their structure."""
import copy

from mmengine.hub import get_config

RESNET_CHANNELS = {18: (64, 128, 256, 512)}

SHIPPED = {
    'detr': 'mmdet::detr/detr_r50_8xb2-150e_coco.py',
    'deformable_detr': 'mmdet::deformable_detr/deformable-detr_r50_16xb2-50e_coco.py',
    'deformable_detr_refine': 'mmdet::deformable_detr/deformable-detr-refine_r50_16xb2-50e_coco.py',
    'deformable_detr_two_stage':
        'mmdet::deformable_detr/deformable-detr-refine-twostage_r50_16xb2-50e_coco.py',
    'conditional_detr': 'mmdet::conditional_detr/conditional-detr_r50_8xb2-50e_coco.py',
    'dab_detr': 'mmdet::dab_detr/dab-detr_r50_8xb2-50e_coco.py',
    'dino': 'mmdet::dino/dino-4scale_r50_8xb2-12e_coco.py',
    'faster_rcnn': 'mmdet::faster_rcnn/faster-rcnn_r50_fpn_1x_coco.py',
    'cascade_rcnn': 'mmdet::cascade_rcnn/cascade-rcnn_r50_fpn_1x_coco.py',
}


def tiny_detector_cfg(name: str, num_classes: int = 3) -> dict:
    """The shipped ``name`` detector's model dict, shrunk."""
    model = copy.deepcopy(get_config(SHIPPED[name]).model.to_dict())
    backbone = model['backbone']
    backbone.update(depth=18, init_cfg=None)
    channels = [RESNET_CHANNELS[18][i] for i in backbone['out_indices']]
    model['neck']['in_channels'] = channels
    for part in ('encoder', 'decoder'):
        if part in model:
            model[part]['num_layers'] = 1
    if 'num_queries' in model:
        model['num_queries'] = 10
        model['test_cfg']['max_per_img'] = 10
    if 'dn_cfg' in model:
        model['dn_cfg']['group_cfg'] = dict(dynamic=True, num_groups=None, num_dn_queries=4)
    if 'bbox_head' in model:
        model['bbox_head']['num_classes'] = num_classes
    if 'roi_head' in model:
        heads = model['roi_head']['bbox_head']
        for head in heads if isinstance(heads, list) else [heads]:
            head['num_classes'] = num_classes
        model['test_cfg']['rpn'].update(nms_pre=200, max_per_img=50)
        model['train_cfg']['rpn_proposal'].update(nms_pre=200, max_per_img=50)
        rcnn = model['train_cfg']['rcnn']
        for stage in rcnn if isinstance(rcnn, list) else [rcnn]:
            stage['sampler']['num'] = 64
    return model
